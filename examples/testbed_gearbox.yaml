# The testbed of examples/testbed.yaml with a gearbox rating of 80 Nm as a bound on the predicted
# joint torque (paper eq. 14, SPEC section 11): hard whenever the motor limits allow it, else relaxed.
name: testbed_gearbox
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
  constraints:              # state bounds over the horizon (eq. 14)
    tau: [-80.0, 80.0]      # the gearbox rating [Nm]
    steps: all              # every prediction step 1..N
    weight: auto            # the relaxation's weight when the bound cannot be met
solver:                     # kind, selection rule and budget chosen offline (see report.md)
  method: auto
joints:
  - name: j1
    motor_inertia: 0.6      # B [kg m^2]
    stiffness: 374.0        # K [Nm/rad]
    link_inertia: 1.0       # M [kg m^2]
    tau_m_max: 100.0        # [Nm]
simulation:                 # the paper's section 5 testbed
  duration: 1.0
  derivatives: numeric      # tau_d', tau_d'' and q'' by filtered differences, as on the testbed
  delay_ticks: 1            # one tick of computation delay
  q_d: 0.25                 # step of 0.25 rad (section 5.2)
  k_d: 100.0
  d_d: 20.0
  fbl: {k_tau: 3429.8, d_tau: 118.2}  # Table 2
  sensors:
    link_encoder_bits: 23   # Heidenhain ECN1023
    motor_encoder_bits: 20  # motor-side encoder of the LWR III joint unit (assumed)
    tau_dot_cutoff_hz: 300.0
  contact:                  # section 5.3: link against a stiff end stop
    stop_angle: 0.0
    stiffness: 20000.0
    damping: 50.0
    base_torque: 40.0
    peak_torque: 130.0
    rise_time: 1.5
    release_time: 2.0
