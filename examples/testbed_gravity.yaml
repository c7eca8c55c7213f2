# The testbed joint of testbed.yaml carrying a load against gravity (a pendulum link,
# g(q) = m g l sin q), held near the horizontal by the compliance loop; the fallback torque
# policy holds the last valid motor torque through short sensor faults, then ramps it to zero
# (docs/faults.md measures what that saves against zero torque).
name: testbed_gravity
precision: float
control_rate_hz: 3000
mpc:
  reference: mnr
  prediction_dt: 0.01
  horizon: 10
  moves: 10
  q_tau: 250.0
  q_tau_dot: 0.1
  r: 1.0e-3
solver:
  method: auto
observer:
  bandwidth_hz: 20.0        # motor-side disturbance observer (reads theta_dot)
safety:                     # on BAD_INPUT / NUMERIC ticks
  fallback: hold
  hold_ticks: 60            # 20 ms of the last valid torque
  ramp_ticks: 120           # then 40 ms of a linear ramp to zero
joints:
  - name: j1
    motor_inertia: 0.6
    stiffness: 374.0
    link_inertia: 1.0
    tau_m_max: 100.0
    plant:
      gravity_torque: 30.0  # m g l [Nm]
simulation:
  duration: 2.0
  substeps: 1
  derivatives: numeric
  delay_ticks: 1
  q_d: 1.5                  # near the horizontal: q = 0 hangs down
  k_d: 300.0
  d_d: 40.0
  sensors:
    link_encoder_bits: 23
    motor_encoder_bits: 20
    tau_dot_cutoff_hz: 300.0
