# The single elastic joint testbed of the paper's section 5 (Tables 1 and 2).
name: testbed
precision: float            # as on the drive's Cortex-M4F
control_rate_hz: 3000
mpc:
  reference: mnr
  prediction_dt: 0.01       # T
  horizon: 10               # N
  moves: 10                 # M
  q_tau: 250.0
  q_tau_dot: 0.1
  r: 1.0e-3
solver:
  iterations: 30
  warm_start: true
joints:
  - name: j1
    motor_inertia: 0.6      # B [kg m^2]
    stiffness: 374.0        # K [Nm/rad]
    link_inertia: 1.0       # M [kg m^2]
    tau_m_max: 100.0        # [Nm]
