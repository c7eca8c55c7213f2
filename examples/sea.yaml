# A joint of your own: a series-elastic actuator from its datasheet. Give the plant, the motor
# limits and the closed-loop behaviour you want; fjgen chooses the prediction step, the weights and
# the solver (report.md says what it chose and why, and checks the closed loop).
name: sea
precision: float              # the drive's Cortex-M4F
control_rate_hz: 4000
mpc:
  reference: mnr              # natural reference: no overshoot of the torque error
  design:                     # the torque loop: e'' + 2 zeta w e' + w^2 e = 0, w = 2 pi bandwidth_hz
    bandwidth_hz: 30.0        # about twice the joint's natural frequency sqrt(K/B) = 14.2 Hz
    damping: 0.9
  # offset_free defaults to true with a design: a constant tau_d is held exactly (SPEC section 12)
solver:
  method: auto
joints:
  - name: sea
    motor_inertia: 0.15       # B: rotor and gearbox, reflected to the joint side [kg m^2]
    stiffness: 1200.0         # K: the spring [Nm/rad]
    link_inertia: 0.8         # [kg m^2]
    tau_m_max: 40.0           # motor torque at the joint side [Nm]; tau_m_min defaults to -40
simulation:
  duration: 1.0
  q_d: 0.25                   # step scenario: link position step [rad]
  k_d: 100.0                  # compliance stiffness of the outer loop [Nm/rad], eq. (21)
  contact:                    # contact scenario: the link against a stiff end stop
    base_torque: 10.0         # torque reference held first [Nm]
    peak_torque: 30.0         # peak of the smooth bump [Nm]
    rise_time: 1.0            # [s]
    release_time: 1.5         # the reference steps to zero here [s]
