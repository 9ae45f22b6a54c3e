# trms-rt configuration. Units are in the key names or in the comment after each value;
# each comment also gives the allowed range and the built-in default.
# Axis order is always [yaw, pitch]; rotor order [tail, main] (tail drives yaw).
# Validate with: trms-rt check-config FILE   Regenerate a template: trms-rt show-config
control:  # Inner loop, 100 Hz: compensator τ = M̄ (μ − φ̂) (eq. 14 with nominal input gain).
  sample_time_s: 0.01  # float >= 0.0001 <= 0.1 [s]; default 0.01
  gamma1: [0.937, 2.128]  # float > 0 [1/s² diag Γ1 [yaw, pitch]]; default [0.937, 2.128]
  gamma2: [1.671, 4.922]  # float > 0 [1/s diag Γ2 [yaw, pitch]]; default [1.671, 4.922]
  input_gain_kgm2: [0.062, 0.065]  # float > 0 [kg·m² diag M̄ [yaw, pitch]; [1, 1] = paper]; default [0.062, 0.065]
  estimator:  # Disturbance estimate, eq. 24, and how rates are obtained from angles.
    mode: "filtered"  # one of filtered, paper_literal; default "filtered"
    rate_filter_hz: [9.494, 6.569]  # float >= 0.1 <= 50 [Hz [yaw, pitch] (2nd-order state-variable filter)]; default [9.494, 6.569]
    disturbance_filter_hz: [0.1003, 0.1739]  # float >= 0 <= 50 [Hz [yaw, pitch] (1st-order low-pass of φ̂; 0 = off)]; default [0.1003, 0.1739]
    applied_torque: "measured"  # one of measured, measured_regularised, commanded; default "measured"
    reaction_compensation: "none"  # one of none, pitch, both; default "none"
  actuator:  # Torque → rotor-speed target (inverse of eq. 9-10) → motor voltage.
    voltage_limit_V: 2.5  # float > 0 <= 24 [V]; default 2.5
    output: "voltage"  # one of voltage, torque; default "voltage"
    speed_gain_V_s_per_rad: [0.03433, 0.03542]  # float >= 0 <= 10 [V·s/rad [tail, main]]; default [0.03433, 0.03542]
    thrust_linear_speed_rad_s: [106.2, 0]  # float >= 0 <= 1000 [rad/s [tail, main]: ω0 of the inverse of F = k(|ω|+ω0)ω]; default [106.2, 0]
    speed_rate_limit_rad_s2: [214.7, 1043]  # float >= 0 [rad/s² [tail, main] while |ω| falls (0 = off)]; default [214.7, 1043]
    reverse_rate_scale: [1, 1]  # float >= 0.1 <= 10 [× on both rate limits while ω < 0 [tail, main]]; default [1, 1]
    speed_rise_rate_limit_rad_s2: [249.1, 982.6]  # float >= 0 [rad/s² [tail, main] while |ω| rises (0 = off)]; default [249.1, 982.6]
    feedforward_rate_limit_rad_s2: [0, 0]  # float >= 0 <= 20000 [rad/s² [tail, main]: two-degree-of-freedom speed target, 0 = off; the speed that the torque on the learning reference needs changes at up to this, and the speed-rate limits act only on the feedback's deviation from it (docs/design.md §6)]; default [0, 0]
    voltage_rate_limit_V_s: [100, 100]  # float >= 0 [V/s [tail, main] slew limit on the motor command, a safety guard that the speed-rate limits keep inactive in normal runs (≤ 70 V/s seen); 0 = off]; default [100, 100]
ilc:  # Outer loop, between trials (eq. 29-35 and beyond).
  law: "norm_optimal"  # one of p_type, norm_optimal; default "norm_optimal"
  period_s: 0.1  # float >= 0.0001 <= 1 [s (outer-loop sample period; multiple of Ts)]; default 0.1
  learning_gain: [100, 100]  # float >= 0 <= 1e+06 [1/s² diag K of eq. 30 (p_type)]; default [100, 100]
  shift: 1  # int >= 1 <= 10 [samples from μ(i) to the error e(i+shift) it learns from; 1 = eq. 33-35]; default 1
  error_weight: 1  # float >= 1e-09 <= 1e+09 [Q of norm-optimal ILC]; default 1
  learn_after_s: [3.13, 0]  # float >= 0 [s [yaw, pitch]: error before this time has weight 0 (time-varying Q)]; default [3.13, 0]
  change_weight: [0.000995, 0.000219]  # float >= 1e-12 <= 1e+09 [S of norm-optimal ILC (Δμ penalty) [yaw, pitch]]; default [0.000995, 0.000219]
  q_filter_s: [1.131, 0.2029]  # float >= 0 <= 10 [s [yaw, pitch] (σ of zero-phase Gaussian Q-filter; 0 = off)]; default [1.131, 0.2029]
  q_filter_steps: "across"  # one of across, split; default "across"
  initial_feedforward: "model_inverse"  # one of zero, model_inverse; default "model_inverse"
  saturation_aware: true  # bool; default true
  feedforward_limit: [20, 20]  # float > 0 [rad/s² |μ| bound [yaw, pitch]]; default [20, 20]
  reject_margin: 0.05  # float >= 0 <= 10 [fraction over the best trial's error]; default 0.05
  max_saturation_share: 0.6  # float >= 0 <= 1 [fraction of a trial's samples with a saturated rotor (either) above which the trial is not learned from (normal runs ≤ 0.28; 1 = off)]; default 0.6
reference:  # Reference trajectories (section IV: square, 0.4 rad, 30 s, 50 %).
  kind: "square"  # one of square, sine, smoothed_square, csv; default "square"
  amplitude_rad: [0.4, 0.4]  # float >= 0 <= 1.5 [rad [yaw, pitch]]; default [0.4, 0.4]
  offset_rad: [0, 0]  # float >= -1.5 <= 1.5 [rad [yaw, pitch]]; default [0, 0]
  period_s: 30  # float > 0.1 [s]; default 30
  duty: 0.5  # float > 0 <= 1 [fraction high]; default 0.5
  transition_s: [4.651, 2.497]  # float >= 0 [s of a step's transition [yaw, pitch] (smoothed_square / learn_on feasible)]; default [4.651, 2.497]
  transition_accel_fraction: [0, 0]  # float >= 0 <= 1 [fraction of transition_s [yaw, pitch] over which a step's speed rises, then holds; 0 with transition_decel_fraction 0 = the quintic (docs/design.md §6)]; default [0, 0]
  transition_decel_fraction: [0, 0]  # float >= 0 <= 1 [fraction of transition_s [yaw, pitch] over which a step's speed falls at its end]; default [0, 0]
  start_transition_s: 6  # float >= 0 [s quintic from the start pose to the reference (learn_on feasible)]; default 6
  csv_file: ""  # str [path, columns t_s,yaw_rad,pitch_rad (kind csv)]; default ""
  learn_on: "feasible"  # one of raw, feasible; default "feasible"
trial:  # One trial of the repeated experiment.
  duration_s: 30  # float > 0.1 [s]; default 30
  initial_angles_rad: [0.4, -0.5]  # float >= -3 <= 3 [rad [yaw, pitch]]; default [0.4, -0.5]
  start: "rest"  # one of rest, continue; default "rest"
  yaw_limit_rad: 2  # float > 0 [rad |yaw| soft limit → abort]; default 2
  pitch_limit_rad: 1.2  # float > 0 [rad |pitch| soft limit → abort]; default 1.2
  max_error_rad: [1, 0.6]  # float > 0 [rad [yaw, pitch]: |learning reference − angle| above this aborts the trial with a safe stop (normal runs stay under 0.51 / 0.33, robustness corners included)]; default [1, 0.6]
  settle_band: 0.02  # float > 0 <= 0.5 [fraction of the step]; default 0.02
  step_bounds:  # Minimum-time settling bound of one reference step (docs/design.md, minimum-time bounds). Each entry has: t_s, axis, bound_s
    - {t_s: 0, axis: "pitch", bound_s: 4.4}
    - {t_s: 15, axis: "yaw", bound_s: 2.2}
    - {t_s: 15, axis: "pitch", bound_s: 2.2}
home:  # Homing: before each trial the loop brings the rig to trial.initial_angles_rad and holds it there.
  max_s: 0  # float >= 0 <= 600 [s homing may take; then the trial starts from where the rig is, and the log says so (0 = off: no homing)]; default 0
  move_s: 3  # float >= 0 <= 60 [s of the quintic from where the rig is to the start pose]; default 3
  band_rad: [0.01, 0.01]  # float > 0 [rad [yaw, pitch]: |start pose − angle| that counts as there]; default [0.01, 0.01]
  settle_s: 1  # float >= 0 <= 60 [s the rig must stay within band_rad before the trial starts]; default 1
settle_plan:  # Settle planning: the yaw μ around each yaw step planned on the rig model between trials (docs/design.md §6).
  after_trial: 0  # int >= 0 <= 1e+06 [trials of the ordinary learning before the first plan (0 = off: no planning)]; default 0
  before_s: 3  # float >= 0 <= 60 [s before each yaw step where the plan may change μ]; default 3
  after_s: 6  # float > 0 <= 60 [s after each yaw step where the plan may change μ]; default 6
  piece_s: 0.2  # float > 0 <= 5 [s μ is held per planned value (a multiple of ilc.period_s)]; default 0.2
  horizon_s: 1  # float >= 0 <= 60 [s after a window's last piece that its residual still reads, at most to the next yaw step (the plan sees what its last pieces do after the window)]; default 1
  settle_s: 3  # float > 0 <= 60 [s after a step from which yaw is planned to hold its final value]; default 3
  move_weight: 0.3  # float >= 0 [weight of |yaw − learning reference| before settle_s]; default 0.3
  hold_weight: 8  # float >= 0 [weight of |yaw − final value| from settle_s]; default 8
  overshoot_weight: 0  # float >= 0 [weight of yaw past the step's final value, in the step's direction, from the step to the window's end (0 = off)]; default 0
  pitch_weight: 3  # float >= 0 [weight of |pitch − learning reference| in the windows]; default 3
  change_weight: 0.02  # float >= 0 [weight of the planned change of μ (rad/s²)]; default 0.02
  damping: 30  # float > 0 [initial Levenberg–Marquardt λ (raised ×4 when a step does not help)]; default 30
  probe_rad_s2: 0.1  # float > 0 <= 10 [rad/s² of the central differences]; default 0.1
  iterations: 1  # int >= 1 <= 20 [Levenberg–Marquardt steps per plan on the model, each with a new Jacobian]; default 1
  trust_margin: 0  # float >= 0 <= 10 [fraction by which a trial's measured cost may exceed the cost the plan before predicted for it for the next plan to take settle_plan.iterations steps; a first plan, or one after a miss, takes one (0 = off: always iterations)]; default 0
  bias_memory: 0.5  # float >= 0 <= 0.99 [fraction of the previous model error kept (0 = the last trial's only)]; default 0.5
  reject_margin: 0.25  # float >= 0 <= 10 [fraction by which a planned trial's settling ratios (summed worst per step) may exceed the kept trial's before its windows are dropped for the kept ones]; default 0.25
  max_rejections: 3  # int >= 1 <= 1000 [plans in a row dropped so before planning stops for the run (the model is not this rig's)]; default 3
  workers: 2  # int >= 1 <= 64 [processes that simulate the model (the loop's core is not one of them)]; default 2
plant:  # TRMS Euler-Lagrange model, eq. 1-11, 41-43 and the appendix table.
  m_b_kg: 0.022  # float >= 0 <= 100 [kg]; default 0.022
  m_cb_kg: 0.068  # float >= 0 <= 100 [kg]; default 0.068
  m_m_kg: 0.014  # float >= 0 <= 100 [kg]; default 0.014
  m_mr_kg: 0.236  # float >= 0 <= 100 [kg]; default 0.236
  m_ms_kg: 0.219  # float >= 0 <= 100 [kg]; default 0.219
  m_t_kg: 0.015  # float >= 0 <= 100 [kg]; default 0.015
  m_tr_kg: 0.221  # float >= 0 <= 100 [kg]; default 0.221
  m_ts_kg: 0.119  # float >= 0 <= 100 [kg]; default 0.119
  m_h_kg: 0  # float >= 0 <= 100 [kg (J3 = m_h h²/3; not in the paper's table)]; default 0
  r_ms_m: 0.155  # float >= 0 <= 10 [m]; default 0.155
  r_ts_m: 0.1  # float >= 0 <= 10 [m]; default 0.1
  h_m: 0.06  # float >= 0 <= 10 [m]; default 0.06
  g_m_s2: 9.8  # float >= 0 <= 100 [m/s²]; default 9.8
  l_t_m: 0.282  # float > 0 <= 10 [m]; default 0.282
  l_m_m: 0.246  # float > 0 <= 10 [m]; default 0.246
  l_b_m: 0.29  # float >= 0 <= 10 [m]; default 0.29
  l_cb_m: 0.276  # float >= 0 <= 10 [m]; default 0.276
  k_g: 0.2  # float >= 0 [gyroscopic constant]; default 0.2
  k_m: 0.0002  # float >= 0 [N·m·s²/rad (main-rotor reaction on yaw)]; default 0.0002
  k_t: 2.6e-05  # float >= 0 [N·m·s²/rad (tail-rotor reaction on pitch)]; default 2.6e-05
  friction_yaw_viscous_Nm_s: 0.03  # float >= 0 [N·m·s/rad]; default 0.03
  friction_yaw_coulomb_Nm: 0.0003  # float >= 0 [N·m]; default 0.0003
  friction_pitch_viscous_Nm_s: 0.0024  # float >= 0 [N·m·s/rad]; default 0.0024
  friction_pitch_coulomb_Nm: 0.000569  # float >= 0 [N·m]; default 0.000569
  cable_stiffness_Nm_per_rad: 0.0016  # float >= 0 [N·m/rad]; default 0.0016
  cable_offset_rad: 0.0002  # float >= -1 <= 1 [rad]; default 0.0002
  main_rotor:  # DC motor + propeller: J_r ω̇ = k_t (G u − k_v ω)/R − b ω − d |ω| ω (Tastemirov et al. 2017).
    resistance_ohm: 8  # float > 0 [Ω]; default 8
    torque_constant_Nm_per_A: 0.0202  # float >= 1e-06 [N·m/A]; default 0.0202
    back_emf_V_s_per_rad: 0.0202  # float >= 0 [V·s/rad]; default 0.0202
    input_gain: 8.5  # float >= 0.001 [V/V (amplifier)]; default 8.5
    inertia_kgm2: 0.000172  # float > 0 [kg·m²]; default 0.000172
    viscous_Nm_s_per_rad: 4.2e-06  # float >= 0 [N·m·s/rad]; default 4.2e-06
    drag_Nm_s2_per_rad2: 4.78e-07  # float >= 0 [N·m·s²/rad²]; default 4.78e-07
    thrust_pos_N_s2_per_rad2: 1.62e-05  # float > 0 [N·s²/rad² (k_f·p, eq. 9-10)]; default 1.62e-05
    thrust_neg_N_s2_per_rad2: 1.08e-05  # float > 0 [N·s²/rad² (k_f·n, eq. 9-10)]; default 1.08e-05
  tail_rotor:  # DC motor + propeller: J_r ω̇ = k_t (G u − k_v ω)/R − b ω − d |ω| ω (Tastemirov et al. 2017).
    resistance_ohm: 8  # float > 0 [Ω]; default 8
    torque_constant_Nm_per_A: 0.0202  # float >= 1e-06 [N·m/A]; default 0.0202
    back_emf_V_s_per_rad: 0.0202  # float >= 0 [V·s/rad]; default 0.0202
    input_gain: 6.5  # float >= 0.001 [V/V (amplifier)]; default 6.5
    inertia_kgm2: 3.22e-05  # float > 0 [kg·m²]; default 3.22e-05
    viscous_Nm_s_per_rad: 3.25e-06  # float >= 0 [N·m·s/rad]; default 3.25e-06
    drag_Nm_s2_per_rad2: 9.8e-08  # float >= 0 [N·m·s²/rad²]; default 9.8e-08
    thrust_pos_N_s2_per_rad2: 1.84e-06  # float > 0 [N·s²/rad² (k_f·p, eq. 9-10)]; default 1.84e-06
    thrust_neg_N_s2_per_rad2: 2.2e-07  # float > 0 [N·s²/rad² (k_f·n, eq. 9-10)]; default 2.2e-07
  sensing:  # Encoders, tachometers and transport delay of the I/O node.
    encoder_counts_per_rev: 4096  # int >= 0 <= 1.67772e+07 [counts/rev (0 = no quantisation)]; default 4096
    angle_noise_rad: 0  # float >= 0 <= 0.1 [rad (1σ)]; default 0
    tacho_noise_rad_s: 1  # float >= 0 <= 100 [rad/s (1σ)]; default 1
    actuation_delay_s: 0.001  # float >= 0 <= 0.05 [s, command to motor (several cycles allowed; whole integration steps)]; default 0.001
    measurement_delay_s: 0  # float >= 0 <= 0.05 [s, rig to the reported sample (whole control periods, rounded)]; default 0
    tacho_bias_rad_s: [0, 0]  # float >= -50 <= 50 [rad/s [tail, main] added to the tachometer readings]; default [0, 0]
  structure:  # Structure a real TRMS may have and the nominal model lacks (the simulated rig's only; the controller
    motor_lag_s: [0, 0]  # float >= 0 <= 0.2 [s [tail, main]: first-order lag of the motor voltage (armature L/R, amplifier); 0 = none]; default [0, 0]
    thrust_exponent: [2, 2]  # float >= 1 <= 3 [[tail, main]: thrust ∝ |ω|^n, equal to the model's at structure.thrust_match_speed_rad_s; 2 = the model's ω|ω|]; default [2, 2]
    thrust_match_speed_rad_s: [150, 250]  # float >= 1 <= 2000 [rad/s [tail, main] where another thrust curve meets the model's]; default [150, 250]
    main_reaction_drag_Nm_s2: 0  # float >= 0 <= 0.001 [N·m·s²/rad²: yaw torque k ω_m|ω_m| cos θ from the main rotor's drag (the model has only k_m ω̇_m); 0 = none]; default 0
    stribeck_ratio: [1, 1]  # float >= 1 <= 10 [[yaw, pitch]: friction at rest over the Coulomb friction (Stribeck); 1 = Coulomb only]; default [1, 1]
    stribeck_speed_rad_s: [0.05, 0.05]  # float >= 0.0001 <= 10 [rad/s [yaw, pitch] over which the static friction decays]; default [0.05, 0.05]
    pitch_offset_rad: 0  # float >= -0.5 <= 0.5 [rad: the beam's centre of mass turned by this about the pitch axis (another hover pitch)]; default 0
  fmu:  # The rig's dynamics from an FMU (FMI 2.0 or 3.0 co-simulation, run with fmpy) instead of the built-in model.
    file: ""  # str [path of the .fmu (relative: to the config file); empty = the built-in model]; default ""
    input_tail: "u_tail"  # str [the FMU's input variable for the tail motor voltage, V]; default "u_tail"
    input_main: "u_main"  # str [the FMU's input variable for the main motor voltage, V]; default "u_main"
    output_yaw: "yaw"  # str [the FMU's output variable for the yaw angle, rad]; default "yaw"
    output_pitch: "pitch"  # str [the FMU's output variable for the pitch angle, rad]; default "pitch"
    output_tail: "omega_tail"  # str [the FMU's output variable for the tail rotor speed, rad/s]; default "omega_tail"
    output_main: "omega_main"  # str [the FMU's output variable for the main rotor speed, rad/s]; default "omega_main"
    start_yaw: "yaw0"  # str [the FMU's parameter set to a trial's start yaw, rad, before its initialisation (empty = none)]; default "yaw0"
    start_pitch: "pitch0"  # str [the FMU's parameter set to a trial's start pitch, rad (empty = none)]; default "pitch0"
  gyroscopic: "yaw_rate"  # one of yaw_rate, paper_literal, off; default "yaw_rate"
  coriolis: "christoffel"  # one of christoffel, paper_literal; default "christoffel"
  actuator: "rotor"  # one of rotor, ideal_torque; default "rotor"
  inertia_scale: 1  # float >= 0.1 <= 10 [×]; default 1
  thrust_scale: 1  # float >= 0.1 <= 10 [×]; default 1
  friction_scale: 1  # float >= 0 <= 10 [×]; default 1
  rotor_inertia_scale: 1  # float >= 0.1 <= 10 [× on both rotors' inertia (their time constants)]; default 1
  reverse_thrust_scale: 1  # float >= 0.1 <= 10 [× on reverse thrust only (thrust asymmetry)]; default 1
  motor_dead_zone_V: [0, 0]  # float >= 0 <= 2 [V [tail, main]: |u| below gives no torque, above is reduced by it]; default [0, 0]
  integration_rate_hz: 1000  # float >= 1000 <= 100000 [Hz]; default 1000
  seed: 1  # int >= 0 [RNG seed of the sensor noise]; default 1
bus:  # The CAN bus to the I/O node (python-can), and the protocol from the DBC.
  interface: "remote"  # str [python-can interface: socketcan (lab PC), remote (loopback hub), virtual (one process)]; default "remote"
  channel: "ws://127.0.0.1:54701/"  # str [python-can channel: can0, vcan0, or the hub's ws:// address]; default "ws://127.0.0.1:54701/"
  interface_options: {}  # extra keyword arguments for can.Bus (e.g. bitrate: 1000000)
  dbc_file: "trms.dbc"  # str [path, relative to this config file]; default "trms.dbc"
  receive_timeout_s: 0.008  # float > 0 <= 1 [s to wait for the measurement frames of a cycle (real time; leaves 2 ms of the 10 ms cycle)]; default 0.008
  frame_age_limit_s: [0.008, 0.008]  # float > 0 <= 1 [s [MEAS_ANGLES, MEAS_ROTOR], real time: SYNC sent → frame received; an older frame is stale, never used (≤ receive_timeout_s; heartbeats: node_heartbeat_timeout_s)]; default [0.008, 0.008]
  lockstep_timeout_s: 2  # float > 0 <= 60 [s to wait for the node in lockstep mode]; default 2
  send_timeout_s: 0.001  # float >= 0 <= 0.1 [s a send may block before it is counted as failed]; default 0.001
  heartbeat_period_s: 0  # float >= 0 <= 10 [s between controller heartbeats; 0 = HB_CONTROLLER's GenMsgCycleTime in the DBC (a node supervises it against that)]; default 0
  reset_ack_timeout_s: 0.5  # float >= 0 <= 60 [s to wait for EMU_RESET_ACK before a trial (emulation); none then: warned once, not awaited again (a real node ignores EMU_RESET); 0 = never wait]; default 0.5
  node_wait_s: 5  # float >= 0.1 <= 600 [s to wait for the I/O node's heartbeat at start]; default 5
  measurement_hold_cycles: 2  # int >= 0 <= 100 [cycles a missing/invalid measurement is held (flagged); one more in a row is a fault → 0 V]; default 2
  node_heartbeat_timeout_s: 0.35  # float >= 0.05 <= 60 [s without a valid node heartbeat → fault (node gone)]; default 0.35
  max_lost_frames: 2  # int >= 0 <= 14 [frames a counter may skip and still be OK_SOME_LOST]; default 2
  e2e_window_cycles: 20  # int >= 1 <= 64 [cycles in each measurement frame kind's E2E window (AUTOSAR E2E_SM style)]; default 20
  e2e_max_errors: 5  # int >= 0 <= 64 [cycles without a usable frame of a kind within the window; more → that kind is invalid → fault (catches intermittent loss that never reaches measurement_hold_cycles in a row)]; default 5
  e2e_min_ok: 1  # int >= 1 <= 64 [usable cycles within the window before a kind is valid (arming needs both measurement kinds valid)]; default 1
emulator:  # The plant emulator acting as the CAN I/O node (hil/).
  mode: "lockstep"  # one of lockstep, realtime; default "lockstep"
  hub_port: 54701  # int >= 1024 <= 65535 [TCP port of the loopback hub on 127.0.0.1]; default 54701
  heartbeat_period_s: 0.1  # float >= 0.01 <= 10 [s between node heartbeats]; default 0.1
  sched_priority: 70  # int >= 0 <= 99 [SCHED_FIFO priority of the emulator and the hub in realtime mode, below the controller's loop.sched_priority (0 = leave SCHED_OTHER); memory locked and collections held between trials as for the loop]; default 70
  faults: []  # One fault the emulator injects (hil/). Each entry has: kind, frame, at_cycle, count, every, probability, delay_s
log:  # MCAP logging (``--log``; ``serve`` logs to its LogsDirectory).
  on_error: "continue"  # one of continue, stop; default "continue"
  queue_size: 8192  # int >= 64 <= 1e+06 [records buffered for the writer thread (full → dropped and counted)]; default 8192
  flush_period_s: 1  # float >= 0.05 <= 10 [s between chunk flushes: the most a killed process loses]; default 1
loop:  # The real-time loop of ``run`` and ``serve`` (the rate is control.sample_time_s).
  overrun_limit: 5  # int >= 1 <= 100000 [overruns within overrun_window_s → safe stop]; default 5
  overrun_window_s: 1  # float >= 0.01 <= 3600 [s]; default 1
  grace_s: 1  # float >= 0 <= 600 [s after start in which overruns are counted but never stop]; default 1
  spin_us: 100  # float >= 0 <= 5000 [µs before each deadline spent spinning instead of sleeping (hides the kernel's wake-up latency; 0 = sleep only)]; default 100
  pause_s: 2  # float >= 0 <= 3600 [s between trials (0 V, node disarmed; the ILC update runs here)]; default 2
  warmup_s: 0.3  # float >= 0 <= 60 [s of disarmed 0 V cycles before the first trial of a run: the link proves itself (E2E windows valid, start-up transients of the processes over) before anything is armed]; default 0.3
  safe_stop_ramp_s: 0.5  # float >= 0 <= 10 [s to ramp the voltages to 0 on a safe stop]; default 0.5
  sched_priority: 80  # int >= 0 <= 99 [SCHED_FIFO priority of the control thread (0 = leave SCHED_OTHER)]; default 80
  lock_memory: true  # bool [mlockall(MCL_CURRENT | MCL_FUTURE) after start-up]; default true
  timer_slack_ns: 1  # int >= 0 <= 1e+06 [ns prctl(PR_SET_TIMERSLACK) of the control thread (0 = leave)]; default 1
  cpu_dma_latency_us: -1  # int >= -1 <= 10000 [µs to hold /dev/cpu_dma_latency at while running (-1 = off)]; default -1
  cpu: -1  # int >= -1 <= 1023 [CPU the control thread is pinned to; the process's other threads go to the other CPUs (-1 = leave)]; default -1
  gil_switch_interval_s: 0.0005  # float >= 1e-05 <= 0.1 [s sys.setswitchinterval: longest the log thread can hold the GIL]; default 0.0005
service:  # ``trms-rt serve``: where state, logs and the control socket live.
  state_dir: ""  # str [learned feedforward; empty = $STATE_DIRECTORY (systemd) or ./state]; default ""
  log_dir: ""  # str [MCAP logs; empty = $LOGS_DIRECTORY (systemd) or ./logs]; default ""
  control_socket: ""  # str [Unix socket of `trms-rt ctl`; empty = $RUNTIME_DIRECTORY/control.sock or /run/trms-rt/control.sock]; default ""
  socket_mode: "0660"  # one of 0600, 0660; default "0660"
node_check:  # ``trms-rt node-check``: the conformance check of an I/O node (docs/protocol.md).
  test_voltage_V: 0.5  # float >= 0.05 <= 1 [V: the only non-zero voltage the check commands, both rotors forward (at most 1 V)]; default 0.5
