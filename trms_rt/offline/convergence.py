"""The convergence checks of a configured ILC law on the designed model (``trms-rt design``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from trms_rt.config import Config


def convergence_report(cfg: Config) -> dict[str, Any]:
    """Everything ``trms-rt design`` prints, as plain data."""
    from trms_rt.control.design import linear_model, lower_triangular_radius, p_type_phi, spectral_radius, two_norm
    from trms_rt.control.ilc import design_ilc, error_map, learning_map
    from trms_rt.control.references import raw_reference
    from trms_rt.runtime.trials import q_filter_breaks

    model = linear_model(cfg.control.gamma1, cfg.control.gamma2, cfg.ilc.period_s)
    n = round(cfg.trial.duration_s / cfg.ilc.period_s)
    per_outer = round(cfg.ilc.period_s / cfg.control.sample_time_s)
    t = np.arange(n * per_outer + 1) * cfg.control.sample_time_s
    raw = raw_reference(cfg.reference, t)
    d = design_ilc(cfg.ilc, model, n, q_filter_breaks(cfg, t, raw, per_outer))
    eig = np.linalg.eigvals(model.A)
    axes = {}
    for a, name in enumerate(("yaw", "pitch")):
        cb = float((model.C @ model.B_hat)[a, a])
        k = cfg.ilc.learning_gain[a]
        phi_p = p_type_phi(d.lifted[a], k)
        lm = learning_map(d, a)
        em = error_map(d, a)
        axes[name] = {
            "CB_hat": cb,
            "p_type_gain": k,
            "p_type_rho_phi": abs(1.0 - cb * k),  # eq. 35 is lower-triangular: ρ = |1 − C B̂ K|
            "p_type_rho_phi_numeric": lower_triangular_radius(phi_p),
            "p_type_phi_2norm": two_norm(phi_p),
            "law_error_map_rho": spectral_radius(em),
            "law_error_map_2norm": two_norm(em),
            "law_learning_map_rho": spectral_radius(lm),
            "law_learning_map_2norm": two_norm(lm),
        }
    return {
        "law": cfg.ilc.law,
        "period_s": cfg.ilc.period_s,
        "samples_per_trial": n,
        "A": model.A.tolist(),
        "A_hat": model.A_hat.tolist(),
        "B_hat": model.B_hat.tolist(),
        "eig_A": [[float(e.real), float(e.imag)] for e in eig],
        "A_hurwitz": bool(np.max(eig.real) < 0),
        "axes": axes,
        "theorem2_p_type_schur": all(v["p_type_rho_phi"] < 1 for v in axes.values()),
        "p_type_monotonic": all(v["p_type_phi_2norm"] < 1 for v in axes.values()),
        "law_converges": all(v["law_learning_map_rho"] < 1 for v in axes.values()),
        "law_monotonic": all(v["law_learning_map_2norm"] <= 1 + 1e-9 for v in axes.values()),
    }
