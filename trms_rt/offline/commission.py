"""Commissioning a rig: candidate configs from its identification, kept by A/B trials on the rig.

``trms-rt commission`` (trms_rt/cli/commission.py) runs the steps; this module holds what is
decided in them, as plain data in and out: which candidates a fit allows (:func:`candidates`),
how each candidate's trials are measured (:func:`measure`), which one is kept
(:func:`choose`), the overlay that is written (:func:`rig_overlay`) and the report's text
(:func:`report_markdown`). The rule of the design: nothing that was not measured on the rig is
kept, and the config as given stays unless another candidate measures better on every step.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from trms_rt.offline.tuning import merge, score_results, share_within

TWO_DOF_OVERLAY = Path(__file__).resolve().parents[1] / "data" / "trms_two_dof.yaml"
NO_WORSE_BY = 0.02  # a step median this much over the shipped one's counts as worse (trial-to-trial noise)


@dataclass(frozen=True)
class Candidate:
    """A config to try on the rig: what it changes in the controller, and the model its planner plans on.

    ``overlay`` goes over the given config; ``model_plant`` are the ``plant:`` keys of the settle
    planner's model (the fit). The rig itself is whatever it is: they never change it.
    """

    name: str
    overlay: dict[str, Any]
    model_plant: dict[str, Any]
    why: str


@dataclass(frozen=True)
class Measured:
    """What a candidate's trials on the rig measured (trials ``score_from``.. scored as tune scores)."""

    name: str
    trials: int  # trials run; fewer than asked: interrupted
    score: float  # tune's score (excess over the step goals, aborts, rejections); lower is better
    aborted: int
    rejected: int
    medians: dict[str, float]  # step label → median ratio to its minimum-time bound
    shares: dict[str, float] = field(default_factory=dict)  # step label → share within 1.5x
    log: str = ""


def two_dof_overlay() -> dict[str, Any]:
    """The shipped two-degree-of-freedom overlay (trms_rt/data/trms_two_dof.yaml) as data."""
    data = yaml.safe_load(TWO_DOF_OVERLAY.read_text(encoding="utf-8"))
    return data if isinstance(data, dict) else {}


def candidates(
    fit_plant: dict[str, Any], fits: bool, input_gain_kgm2: tuple[float, float], fit_helps: bool = True
) -> list[Candidate]:
    """The configs a fit allows, the given one first.

    Parameters
    ----------
    fit_plant : dict
        identify's ``plant:`` keys of the rig.
    fits : bool
        identify's verdict: the model's structure explains the rig's logs.
    input_gain_kgm2 : (2,) float
        M̄ [yaw, pitch] kg·m² of the fitted rig (eq. 14).
    fit_helps : bool
        The fitted plant replays the logs better than the given config's plant does; if not, the
        given plant already describes the rig and the candidates plan on it.

    A fit whose structure does not explain the rig allows nothing else: its scales are the
    nearest the model gets, not the rig's, and a design planned on them made every config worse
    on such a rig (docs/design.md, "Commissioning a rig").
    """
    given = Candidate("given", {}, {}, "the config as given")
    if not fits:
        return [given]
    two_dof = two_dof_overlay()
    if not fit_helps or not all(math.isfinite(g) and g > 0 for g in input_gain_kgm2):
        return [
            given,
            Candidate("two_dof", two_dof, {}, "the two-degree-of-freedom design, planning on the given plant"),
        ]
    fitted = {"control": {"input_gain_kgm2": [float(f"{g:.5g}") for g in input_gain_kgm2]}}
    return [
        given,
        Candidate("fitted", fitted, fit_plant, "M̄ of the fitted rig (inertia over thrust, eq. 14)"),
        Candidate("two_dof", two_dof, fit_plant, "the two-degree-of-freedom design, planning on the fitted rig"),
        Candidate("two_dof fitted", merge(two_dof, fitted), fit_plant, "both"),
    ]


def measure(name: str, results: list[dict[str, Any]], score_from: int, log: str = "") -> Measured:
    """A candidate's :class:`Measured` from its trials' ``TrialResult.as_dict()`` list."""
    score, aborted, rejected, medians = score_results(results, score_from)
    return Measured(name, len(results), score, aborted, rejected, medians, share_within(results, score_from), log)


def worse_steps(m: Measured, given: Measured, by: float = NO_WORSE_BY) -> list[str]:
    """The steps on which ``m``'s median is worse than ``given``'s by more than ``by`` (a fraction)."""
    return [k for k, v in given.medians.items() if not m.medians.get(k, math.inf) <= v * (1.0 + by)]


def mean_ratio(m: Measured) -> float:
    """The mean of a candidate's step medians: what decides between candidates that meet every goal."""
    return sum(m.medians.values()) / len(m.medians) if m.medians else math.inf


def better(m: Measured, than: Measured, by: float = NO_WORSE_BY) -> bool:
    """``m`` measured better than ``than``: a lower score, or the same score and a mean ratio lower by ``by``."""
    if m.score < than.score - by:
        return True
    return m.score <= than.score + by and mean_ratio(m) < mean_ratio(than) * (1.0 - by)


def choose(measured: list[Measured], trials: int) -> tuple[Measured, list[str]]:
    """The candidate to keep, and a sentence per candidate saying why it was or was not.

    ``measured[0]`` is the given config. Another is kept only when it ran all ``trials``, had no
    abort, no more rejected updates, no step worse than the given config's (:func:`worse_steps`)
    and measured :func:`better` than the best so far: within trial-to-trial noise, the given stays.
    """
    given = measured[0]
    kept, why = given, [f"{given.name}: the reference (score {given.score:.3f}, mean ratio {mean_ratio(given):.2f}x)"]
    for m in measured[1:]:
        worse = worse_steps(m, given)
        if m.trials < trials:
            why.append(f"{m.name}: not kept, ran {m.trials} of {trials} trials")
        elif m.aborted:
            why.append(f"{m.name}: not kept, {m.aborted} trial(s) aborted")
        elif m.rejected > given.rejected:
            why.append(f"{m.name}: not kept, {m.rejected} rejected update(s) against {given.rejected}")
        elif worse:
            steps = ", ".join(f"{k} {m.medians.get(k, math.inf):.2f}x against {given.medians[k]:.2f}x" for k in worse)
            why.append(f"{m.name}: not kept, worse on {steps}")
        elif not better(m, kept):
            why.append(
                f"{m.name}: not kept, score {m.score:.3f} and mean ratio {mean_ratio(m):.2f}x are not better than "
                f"{kept.name}'s ({kept.score:.3f}, {mean_ratio(kept):.2f}x) by {NO_WORSE_BY:.0%}"
            )
        else:
            why.append(
                f"{m.name}: better than {kept.name} (score {m.score:.3f}, mean ratio {mean_ratio(m):.2f}x against "
                f"{kept.score:.3f}, {mean_ratio(kept):.2f}x)"
            )
            kept = m
    return kept, why


def rig_overlay(kept: Candidate) -> dict[str, Any]:
    """What ``DIR/rig.yaml`` holds: exactly what was measured on the rig (an empty dict: the given config)."""
    out = copy.deepcopy(kept.overlay)
    if kept.model_plant and _plans(kept.overlay):
        out = merge(out, {"plant": kept.model_plant})  # the planner's model is part of what was measured
    return out


def _plans(overlay: dict[str, Any]) -> bool:
    return bool((overlay.get("settle_plan") or {}).get("after_trial"))


def measured_table(measured: list[Measured]) -> list[str]:
    """Markdown rows: one per candidate, each step's median ratio and share within 1.5x."""
    steps = list(dict.fromkeys(k for m in measured for k in m.medians))
    head = "| candidate | trials | " + " | ".join(steps) + " | aborts | rejected | score |"
    rows = [head, "|" + "---|" * (len(steps) + 5)]
    for m in measured:
        cells = [f"{m.medians[k]:.2f}x ({m.shares.get(k, 0.0):.0%})" if k in m.medians else "-" for k in steps]
        rows.append(
            f"| {m.name} | {m.trials} | " + " | ".join(cells) + f" | {m.aborted} | {m.rejected} | {m.score:.3f} |"
        )
    return rows


@dataclass
class CommissionReport:
    """What a commissioning did, step by step, for ``report.md`` (filled in as the steps run)."""

    command: str
    rig: str  # what the rig is: a node on a bus, or the emulator with its plant
    steps: list[tuple[str, str]] = field(default_factory=list)  # (step, what it found)
    fit_lines: list[str] = field(default_factory=list)
    measured: list[Measured] = field(default_factory=list)
    choice: list[str] = field(default_factory=list)
    kept: str = ""
    figures: list[str] = field(default_factory=list)
    interrupted: str = ""


def report_markdown(rep: CommissionReport) -> str:
    """``report.md``: the rig, each step's finding, the fit, the candidates' table and the choice."""
    lines = [f"# Commissioning report: {rep.rig}", "", f"Command: `{rep.command}`", ""]
    if rep.interrupted:
        lines += [f"**Interrupted** ({rep.interrupted}): what is below was done; what is not, was not.", ""]
    lines += ["## Steps", ""] + [f"- **{s}**: {what}" for s, what in rep.steps] + [""]
    if rep.fit_lines:
        lines += ["## Identification", "", "```", *rep.fit_lines, "```", ""]
    if rep.measured:
        lines += [
            "## A/B trials on the rig",
            "",
            "Median ratio of each step to its minimum-time bound (share of",
            "scored trials within 1.5x); score as `trms-rt tune` scores, lower is better.",
            "",
        ]
        lines += measured_table(rep.measured) + [""] + [f"- {w}" for w in rep.choice] + [""]
    if rep.kept:
        lines += ["## Kept", "", rep.kept, ""]
    if rep.figures:
        lines += ["## Figures (the kept candidate's trials)", ""] + [f"![{Path(f).stem}]({f})" for f in rep.figures]
    return "\n".join(lines).rstrip() + "\n"
