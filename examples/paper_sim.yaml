# The simulation study of the paper's section 4: one joint, |tau_m| <= 200 Nm, 1 kHz.
name: paper_sim
precision: double
control_rate_hz: 1000
mpc:
  reference: mnr
  prediction_dt: 0.005      # T
  horizon: 10               # N
  moves: 10                 # M = N, P = I
  q_tau: 500.0
  q_tau_dot: 0.0
  r: 1.0e-3
solver:                     # kind, selection rule and budget chosen offline (see report.md)
  method: auto
target:                     # double precision wants an FPU that does it: the Cortex-M7's (STM32F7 class)
  cpu: cortex-m7
  clock_hz: 216.0e6
joints:
  - name: j1
    motor_inertia: 1.6
    stiffness: 600.0
    link_inertia: 2.0
    tau_m_max: 200.0
simulation:                 # the paper's section 4: ideal sensors, model-based derivatives
  duration: 0.6
  derivatives: model
  q_d: 1.0                  # step of 1 rad at t = 0
  k_d: 200.0                # D_d = 2 sqrt(K_d m) = 40 by default
  fbl: {k_tau: 2.5e+5, d_tau: 1.0e+3}   # B K^-1 K_tau = 666.7, B K^-1 D_tau = 2.7 (SPEC section 7)
