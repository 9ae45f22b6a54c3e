# trms-rt configuration overlay: only what differs from trms.yaml (= the built-in defaults),
# so `-c config/paper_p_type.yaml` alone and `-c config/trms.yaml -c config/paper_p_type.yaml` are the same.
# Check: trms-rt check-config config/trms.yaml config/paper_p_type.yaml; every key: trms-rt show-config -c config/paper_p_type.yaml
#
# The paper's outer loop for comparison (section III.C): P-type ILC, eq. 30, from μ_0 = 0, learning
# on the raw square, no Q-filter, no saturation handling, no update rejection. The inner loop is the
# same as config/trms.yaml, because the literal compensator (M̄ = I) diverges on this plant.
ilc:  # Outer loop, between trials (eq. 29-35 and beyond).
  law: "p_type"  # one of p_type, norm_optimal; default "norm_optimal"
  learn_after_s: [0, 0]  # float >= 0 [s [yaw, pitch]: error before this time has weight 0 (time-varying Q)]; default [3.13, 0]
  change_weight: [0.0001, 0.0001]  # float > 0 [S of norm-optimal ILC (Δμ penalty) [yaw, pitch]]; default [0.000995, 0.000219]
  q_filter_s: [0, 0]  # float >= 0 <= 10 [s [yaw, pitch] (σ of zero-phase Gaussian Q-filter; 0 = off)]; default [1.131, 0.2029]
  initial_feedforward: "zero"  # one of zero, model_inverse; default "model_inverse"
  saturation_aware: false  # bool; default true
  reject_margin: 10  # float >= 0 <= 10 [fraction over the best trial's error]; default 0.05
reference:  # Reference trajectories (section IV: square, 0.4 rad, 30 s, 50 %).
  transition_s: [3.4, 2.4]  # float >= 0 [s of a step's transition [yaw, pitch] (smoothed_square / learn_on feasible)]; default [4.651, 2.497]
  learn_on: "raw"  # one of raw, feasible; default "feasible"
