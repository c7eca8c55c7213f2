# A seven-joint lightweight arm with elastic joints: stiff, heavy shoulder drives and soft,
# light wrist drives. Wrist joints use fewer free moves (move blocking) and the constant
# reference, to show per-joint overrides.
name: arm7
precision: float
control_rate_hz: 3000
mpc:
  reference: mnr
  prediction_dt: 0.004
  horizon: 10
  moves: 10
  q_tau: 250.0
  q_tau_dot: 0.05
  r: 1.0e-3
  # zero static error (SPEC section 12): with these weights the paper's formulation would hold only
  # 27-29 % of a constant command on the stiff joints and invert it on the forearm (report.md,
  # closed loop); the MNR joints' tables are the paper's, the shift by tau_d is the only change
  offset_free: true
solver:                     # kind, selection rule and budget chosen offline (see report.md)
  method: auto
observer:                 # motor-side disturbance observer (gear friction): the step adds tau_f_hat
  bandwidth_hz: 40.0
joints:
  - {name: shoulder_pan,  motor_inertia: 1.30, stiffness: 15000.0, link_inertia: 3.5, tau_m_max: 200.0}
  - {name: shoulder_lift, motor_inertia: 1.30, stiffness: 15000.0, link_inertia: 3.0, tau_m_max: 200.0, tau_m_min: -180.0}
  - {name: upper_arm,     motor_inertia: 0.80, stiffness: 9000.0,  link_inertia: 1.6, tau_m_max: 120.0}
  - {name: elbow,         motor_inertia: 0.80, stiffness: 9000.0,  link_inertia: 1.2, tau_m_max: 120.0}
  - name: forearm
    motor_inertia: 0.40
    stiffness: 4000.0
    link_inertia: 0.50
    tau_m_max: 60.0
    mpc: {moves: 5}
  - name: wrist_1
    motor_inertia: 0.25
    stiffness: 2500.0
    link_inertia: 0.20
    tau_m_max: 40.0
    mpc: {reference: mcr, q_tau_dot: 0.0, blocking: [1, 1, 2, 2, 4], offset_free: false}
  - name: wrist_2
    motor_inertia: 0.25
    stiffness: 2500.0
    link_inertia: 0.10
    tau_m_max: 40.0
    mpc: {reference: mcr, q_tau_dot: 0.0, blocking: [1, 1, 2, 2, 4], offset_free: false}
