# The gearbox rating of examples/testbed_gearbox.yaml as an explicit law: the bound on the first
# prediction step (10 ms ahead, re-planned every tick) with five moves, whose partition fits a
# drive's flash (auto chooses the law; with all ten steps, as in testbed_gearbox, it takes the
# active set).
# The law is the same problem the active set solves (hard whenever the motor limits allow it,
# else relaxed), partitioned offline over theta = (tau, tau', tau_d, tau_d', c); see report.md.
name: testbed_gearbox_explicit
precision: float            # as on the drive's Cortex-M4F
control_rate_hz: 3000
mpc:
  reference: mnr
  prediction_dt: 0.01       # T
  horizon: 10               # N
  moves: 5                  # M (the partition grows fast with M)
  q_tau: 250.0
  q_tau_dot: 0.1
  r: 1.0e-3
  constraints:
    tau: [-80.0, 80.0]      # the gearbox rating [Nm]
    steps: [1]              # the first prediction step
    weight: auto
solver:
  method: auto              # auto partitions one bounded step; report.md gives regions, flash, cost
joints:
  - name: j1
    motor_inertia: 0.6      # B [kg m^2]
    stiffness: 374.0        # K [Nm/rad]
    link_inertia: 1.0       # M [kg m^2]
    tau_m_max: 100.0        # [Nm]
simulation:                 # the paper's section 5 testbed
  duration: 1.0
  derivatives: numeric
  delay_ticks: 1
  q_d: 0.25
  k_d: 100.0
  d_d: 20.0
  fbl: {k_tau: 3429.8, d_tau: 118.2}
  sensors:
    link_encoder_bits: 23
    motor_encoder_bits: 20
    tau_dot_cutoff_hz: 300.0
  contact:
    stop_angle: 0.0
    stiffness: 20000.0
    damping: 50.0
    base_torque: 40.0
    peak_torque: 130.0
    rise_time: 1.5
    release_time: 2.0
