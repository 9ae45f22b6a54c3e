"""What commissioning decides: the candidates a fit allows, the one kept, the overlay written."""

from __future__ import annotations

import math

from trms_rt.offline.commission import (
    Candidate,
    CommissionReport,
    Measured,
    better,
    candidates,
    choose,
    measure,
    report_markdown,
    rig_overlay,
    worse_steps,
)

FIT = {"inertia_scale": 1.3, "thrust_scale": 0.8}


def m(name: str, yaw: float, pitch: float = 1.05, score: float | None = None, **kw) -> Measured:
    medians = {"pitch@0": 1.2, "yaw@15": yaw, "pitch@15": pitch}
    return Measured(
        name,
        kw.pop("trials", 10),
        max(0.0, yaw / 1.5 - 1) / 3 if score is None else score,
        medians=medians,
        **{"aborted": 0, "rejected": 0, **kw},
    )


def test_a_fit_that_does_not_explain_the_rig_allows_only_the_given_config():
    assert [c.name for c in candidates(FIT, fits=False, input_gain_kgm2=(0.1, 0.1))] == ["given"]


def test_a_fit_that_explains_the_rig_allows_its_gain_and_the_two_dof_design_planned_on_it():
    cs = candidates(FIT, fits=True, input_gain_kgm2=(0.1, 0.11))
    assert [c.name for c in cs] == ["given", "fitted", "two_dof", "two_dof fitted"]
    assert cs[1].overlay == {"control": {"input_gain_kgm2": [0.1, 0.11]}} and cs[1].model_plant == FIT
    assert cs[2].overlay["settle_plan"]["after_trial"] > 0 and cs[2].model_plant == FIT
    assert cs[3].overlay["control"]["input_gain_kgm2"] == [0.1, 0.11] and "feedforward_rate_limit_rad_s2" in str(cs[3])


def test_a_fit_no_better_than_the_given_plant_plans_on_the_given_plant():
    cs = candidates(FIT, fits=True, input_gain_kgm2=(0.1, 0.1), fit_helps=False)
    assert [(c.name, c.model_plant) for c in cs] == [("given", {}), ("two_dof", {})]


def test_the_given_config_stays_unless_another_is_better_on_every_step():
    given, worse_pitch, better_yaw = m("given", 2.3), m("a", 1.4, pitch=1.2), m("b", 1.4)
    kept, why = choose([given, worse_pitch, better_yaw], trials=10)
    assert kept is better_yaw
    assert "worse on pitch@15 1.20x against 1.05x" in why[1] and why[2].startswith("b: better than given")


def test_noise_does_not_replace_the_given_config():
    given, same = m("given", 1.40, score=0.0), m("noise", 1.39, score=0.0)
    assert not better(same, given)
    assert choose([given, same], trials=10)[0] is given


def test_an_interrupted_aborted_or_rejecting_candidate_is_never_kept():
    given = m("given", 2.3)
    for bad in (m("short", 1.4, trials=7), m("abort", 1.4, aborted=1), m("reject", 1.4, rejected=2)):
        kept, why = choose([given, bad], trials=10)
        assert kept is given and "not kept" in why[1], why


def test_a_missing_step_counts_as_worse():
    given = m("given", 2.3)
    partial = Measured("partial", 10, 0.0, 0, 0, {"pitch@0": 1.2})
    assert worse_steps(partial, given) == ["yaw@15", "pitch@15"]


def test_measure_scores_as_tune_does():
    results = [
        {"trial": k, "aborted": False, "update": "accepted", "steps": [{"axis": "yaw", "t_s": 15.0, "ratio": r}]}
        for k, r in enumerate([3.0, 2.0, 1.5, None], start=1)
    ]
    got = measure("x", results, score_from=3)
    assert got.medians == {"yaw@15": (1.5 + 10.0) / 2} and got.trials == 4 and math.isclose(got.score, 5.75 / 1.5 - 1)
    assert got.shares == {"yaw@15": 0.5}


def test_rig_yaml_holds_exactly_what_was_measured():
    assert rig_overlay(Candidate("given", {}, {}, "")) == {}
    gain = {"control": {"input_gain_kgm2": [0.1, 0.1]}}
    assert rig_overlay(Candidate("fitted", gain, FIT, "")) == gain  # no planner: the fit changed nothing measured
    planned = {"settle_plan": {"after_trial": 4}}
    assert rig_overlay(Candidate("two_dof", planned, FIT, "")) == {**planned, "plant": FIT}


def test_the_report_says_what_was_done_and_that_it_was_interrupted():
    rep = CommissionReport("trms-rt commission -o d", "the emulated rig", interrupted="by SIGINT")
    rep.steps.append(("identify", "the model's structure fits"))
    rep.measured = [m("given", 2.3)]
    text = report_markdown(rep)
    assert "**Interrupted** (by SIGINT)" in text and "- **identify**: the model's structure fits" in text
    assert "| given | 10 | 1.20x (0%) | 2.30x (0%) | 1.05x (0%) | 0 | 0 |" in text
