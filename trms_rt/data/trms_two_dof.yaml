# trms-rt configuration overlay: only what differs from trms.yaml (= the built-in defaults),
# so `-c config/trms_two_dof.yaml` alone and `-c config/trms.yaml -c config/trms_two_dof.yaml` are the same.
# Check: trms-rt check-config config/trms.yaml config/trms_two_dof.yaml; every key: trms-rt show-config -c config/trms_two_dof.yaml
# Opt-in variant: the two-degree-of-freedom tail target and homing (docs/design.md §6, "The two-
# degree-of-freedom tail target"). Differs from trms.yaml in control.gamma1[0], home.max_s,
# ilc.reject_margin, control.actuator.feedforward_rate_limit_rad_s2, reference.transition_s[0],
# ilc.change_weight[0], ilc.learn_after_s[0], ilc.q_filter_s[0], and the yaw step's speed profile
# reference.transition_accel_fraction[0] and reference.transition_decel_fraction[0] (§6, "The
# speed-limited yaw step"); and it plans the yaw steps between trials (settle_plan, §6; with
# settle_plan.overshoot_weight, "The overshoot term").
control:  # Inner loop, 100 Hz: compensator τ = M̄ (μ − φ̂) (eq. 14 with nominal input gain).
  gamma1: [1.15, 2.128]  # float > 0 [1/s² diag Γ1 [yaw, pitch]]; default [0.937, 2.128]
  actuator:  # Torque → rotor-speed target (inverse of eq. 9-10) → motor voltage.
    feedforward_rate_limit_rad_s2: [412.5, 0]  # float >= 0 <= 20000 [rad/s² [tail, main]: two-degree-of-freedom speed target, 0 = off; the speed that the torque on the learning reference needs changes at up to this, and the speed-rate limits act only on the feedback's deviation from it (docs/design.md §6)]; default [0, 0]
ilc:  # Outer loop, between trials (eq. 29-35 and beyond).
  learn_after_s: [1.5, 0]  # float >= 0 [s [yaw, pitch]: error before this time has weight 0 (time-varying Q)]; default [3.13, 0]
  change_weight: [0.000871, 0.000219]  # float > 0 [S of norm-optimal ILC (Δμ penalty) [yaw, pitch]]; default [0.000995, 0.000219]
  q_filter_s: [1.28, 0.2029]  # float >= 0 <= 10 [s [yaw, pitch] (σ of zero-phase Gaussian Q-filter; 0 = off)]; default [1.131, 0.2029]
  reject_margin: 0.1  # float >= 0 <= 10 [fraction over the best trial's error]; default 0.05
reference:  # Reference trajectories (section IV: square, 0.4 rad, 30 s, 50 %).
  transition_s: [3.2, 2.4]  # float >= 0 [s of a step's transition [yaw, pitch] (smoothed_square / learn_on feasible)]; default [4.651, 2.497]
  transition_accel_fraction: [0.15, 0]  # float >= 0 <= 1 [fraction of transition_s [yaw, pitch] over which a step's speed rises, then holds; 0 with transition_decel_fraction 0 = the quintic (docs/design.md §6)]; default [0, 0]
  transition_decel_fraction: [0.35, 0]  # float >= 0 <= 1 [fraction of transition_s [yaw, pitch] over which a step's speed falls at its end]; default [0, 0]
home:  # Homing: before each trial the loop brings the rig to trial.initial_angles_rad and holds it there.
  max_s: 15  # float >= 0 <= 600 [s homing may take; then the trial starts from where the rig is, and the log says so (0 = off: no homing)]; default 0
settle_plan:  # Settle planning: the yaw μ around each yaw step planned on the rig model between trials (docs/design.md §6).
  after_trial: 4  # int >= 0 <= 1e+06 [trials of the ordinary learning before the first plan (0 = off: no planning)]; default 0
  overshoot_weight: 20  # float >= 0 [weight of yaw past the step's final value, in the step's direction, from the step to the window's end (0 = off)]; default 0
  iterations: 3  # int >= 1 <= 20 [Levenberg–Marquardt steps per plan on the model, each with a new Jacobian]; default 1
  trust_margin: 0.25  # float >= 0 <= 10 [fraction by which a trial's measured cost may exceed the cost the plan before predicted for it for the next plan to take settle_plan.iterations steps; a first plan, or one after a miss, takes one (0 = off: always iterations)]; default 0
