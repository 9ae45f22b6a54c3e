# trms-rt configuration overlay: only what differs from trms.yaml (= the built-in defaults),
# so `-c config/trms_two_period.yaml` alone and `-c config/trms.yaml -c config/trms_two_period.yaml` are the same.
# Check: trms-rt check-config config/trms.yaml config/trms_two_period.yaml; every key: trms-rt show-config -c config/trms_two_period.yaml
#
# Two periods of the paper's square: a 60 s trial with steps at 0, 15, 30 and 45 s, so that the
# up-step of t = 30 s (both axes +0.8 rad together) is learned and judged too. Everything else
# is config/trms.yaml; the bounds of the later steps are in docs/design.md, minimum-time bounds.
trial:  # One trial of the repeated experiment.
  duration_s: 60  # float > 0.1 [s]; default 30
  step_bounds:  # Minimum-time settling bound of one reference step (docs/design.md, minimum-time bounds). Each entry has: t_s, axis, bound_s
    - {t_s: 0, axis: "pitch", bound_s: 4.4}
    - {t_s: 15, axis: "yaw", bound_s: 2.2}
    - {t_s: 15, axis: "pitch", bound_s: 2.2}
    - {t_s: 30, axis: "yaw", bound_s: 2.26}
    - {t_s: 30, axis: "pitch", bound_s: 2.26}
    - {t_s: 45, axis: "yaw", bound_s: 2.2}
    - {t_s: 45, axis: "pitch", bound_s: 2.2}
