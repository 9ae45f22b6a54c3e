"""The figure of a tuning study: how the score fell, and where the best settings sit in the space.

``study_data`` returns the arrays behind the figure (a test checks them against the CSV);
``study_plot_png`` draws them with headless matplotlib (extra ``report``).
"""

from __future__ import annotations

import io
import itertools
import math
from pathlib import Path
from typing import Any

from trms_rt.offline.tuning import SPACE, read_rows


def study_data(results_csv: Path) -> dict[str, Any]:
    """Scores in candidate order, the best so far, and the best candidate's settings in [0, 1] of the space.

    A setting at 0 or 1 sits on a bound of ``tuning.SPACE``: the optimum may lie beyond it.
    """
    rows = read_rows(results_csv)
    if not rows:
        raise ValueError(f"{results_csv}: no candidates yet")
    scores = [s for _, s in rows]
    best_so_far = list(itertools.accumulate(scores, min))
    params = rows[scores.index(min(scores))][0]
    position = {}
    for key, (lo, hi, log) in SPACE.items():
        v = params[key]
        position[key] = (math.log(v / lo) / math.log(hi / lo)) if log else (v - lo) / (hi - lo)
    return {"scores": scores, "best_so_far": best_so_far, "best_params": params, "position": position}


def study_plot_png(results_csv: Path) -> tuple[bytes, dict[str, Any]]:
    """Draw :func:`study_data` of ``results_csv``; returns the PNG's bytes and the data.

    The caller writes the bytes (as a new file): ``savefig`` given a name without a suffix would
    add ``.png`` to it, past the check that the name was free.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = study_data(results_csv)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [1.2, 1]})
    n = range(1, len(d["scores"]) + 1)
    shown = lambda xs: [x if math.isfinite(x) and x < 1e8 else float("nan") for x in xs]  # a failed candidate
    ax1.plot(n, shown(d["scores"]), "o", ms=4, color="0.55", label="candidate")
    ax1.plot(n, shown(d["best_so_far"]), "-", color="C0", label="best so far")
    ax1.set_xlabel("candidate")
    ax1.set_ylabel("score (lower is better; 0 = every step at its goal)")
    ax1.set_title(f"{results_csv.name}: {len(d['scores'])} candidates, best {min(d['scores']):.4g}")
    ax1.legend()
    ax1.grid(alpha=0.3)
    keys = list(d["position"])
    ax2.barh(range(len(keys)), [d["position"][k] for k in keys], color="C1")
    for i, k in enumerate(keys):
        ax2.text(0.01, i, f"{d['best_params'][k]:.4g}", va="center", fontsize=8)
    ax2.set_yticks(range(len(keys)), keys, fontsize=8)
    ax2.set_xlim(0, 1)
    ax2.axvline(0.0, color="k", lw=0.8)
    ax2.axvline(1.0, color="k", lw=0.8)
    ax2.set_xlabel("best candidate's setting within the search space (0 = low bound, 1 = high)")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png")
    plt.close(fig)
    return buf.getvalue(), d
