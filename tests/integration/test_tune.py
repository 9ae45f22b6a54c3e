"""`trms-rt tune`: Optuna over plants x seeds on a process pool or a Dask cluster; resumable CSV."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest
import yaml

from trms_rt.cli import main
from trms_rt.offline.tuning import (
    CSV_FIELDS,
    SPACE,
    apply_params,
    current_params,
    read_rows,
    score_results,
    share_within,
)

ROOT = Path(__file__).resolve().parents[2]


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    return main(list(argv), out, err), out.getvalue(), err.getvalue()


@pytest.fixture
def short_config(tmp_path) -> Path:
    c = yaml.safe_load((ROOT / "config" / "trms.yaml").read_text())
    c["trial"].update(duration_s=8.0, step_bounds=[{"t_s": 0, "axis": "pitch", "bound_s": 4.4}])
    c["ilc"]["max_saturation_share"] = 1.0
    c["bus"]["dbc_file"] = str(ROOT / "config" / "trms.dbc")
    p = tmp_path / "short.yaml"
    p.write_text(yaml.safe_dump(c))
    return p


def tune(cfg: Path, tmp: Path, *extra: str, budget: int = 3, out: str = "tuned.yaml") -> tuple[int, str, str]:
    return run(
        "tune",
        "-c",
        str(cfg),
        "--budget",
        str(budget),
        "--trials",
        "2",
        "--score-from",
        "2",
        "--seeds",
        "1",
        "--plants",
        "nominal,thrust x0.8",
        "--results",
        str(tmp / "r.csv"),
        "-o",
        str(tmp / out),
        *extra,
    )


def test_a_study_writes_every_candidate_and_the_best_overlay_and_resumes(short_config, tmp_path):
    code, out, err = tune(short_config, tmp_path, "--workers", "2")
    assert code == 0, err
    rows = list(csv.DictReader(open(tmp_path / "r.csv")))
    assert [int(r["candidate"]) for r in rows] == [1, 2, 3] and list(rows[0]) == CSV_FIELDS
    first = {k: float(rows[0][k]) for k in SPACE}  # the config's own settings are tried first
    base = yaml.safe_load(short_config.read_text())
    assert first == pytest.approx(current_params(base), rel=1e-5)
    overlay = yaml.safe_load((tmp_path / "tuned.yaml").read_text())
    assert set(overlay) == {"control", "ilc", "reference"} and len(overlay["ilc"]["q_filter_s"]) == 2
    from trms_rt.config import load_config

    tuned = load_config([short_config, tmp_path / "tuned.yaml"])  # applied as a layer, as its header says
    assert list(tuned.ilc.q_filter_s) == pytest.approx(overlay["ilc"]["q_filter_s"])
    assert f"-c {tmp_path / 'tuned.yaml'}" in (tmp_path / "tuned.yaml").read_text().splitlines()[0]
    code, out, err = tune(short_config, tmp_path, "--workers", "1", "--resume", budget=5, out="tuned2.yaml")
    assert code == 0, err
    assert "2 candidate(s) evaluated" in out
    assert [int(r["candidate"]) for r in csv.DictReader(open(tmp_path / "r.csv"))] == [1, 2, 3, 4, 5]


def test_a_dask_cluster_runs_the_evaluations(short_config, tmp_path):
    distributed = pytest.importorskip(
        "distributed", reason="dask.distributed is not installed (pip install 'trms-rt[tune]')"
    )
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1"
    ) as cluster:
        code, out, err = tune(short_config, tmp_path, "--scheduler", cluster.scheduler_address, budget=2)
    assert code == 0, err
    assert "dask scheduler tcp://127.0.0.1:" in err and "(2 workers, 2 threads)" in err
    assert len(read_rows(tmp_path / "r.csv")) == 2


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--plants", "moon"], "unknown plant(s) 'moon'"),
        (["--score-from", "3"], "--score-from 3 is after the last trial"),
    ],
)
def test_bad_arguments_are_refused(short_config, tmp_path, extra, needle):
    code, _, err = run(
        "tune",
        "-c",
        str(short_config),
        "--trials",
        "2",
        "-o",
        str(tmp_path / "t.yaml"),
        "--results",
        str(tmp_path / "r.csv"),
        *extra,
    )
    assert code == 2 and needle in err and not (tmp_path / "t.yaml").exists()


def test_nothing_is_overwritten_and_a_foreign_csv_is_not_resumed(short_config, tmp_path):
    (tmp_path / "r.csv").write_text("a,b\n1,2\n")
    code, _, err = tune(short_config, tmp_path)
    assert code == 2 and "add --resume" in err
    code, _, err = tune(short_config, tmp_path, "--resume")
    assert code == 2 and "not those of `trms-rt tune` results" in err and "bug" not in err
    (tmp_path / "tuned.yaml").write_text("mine\n")
    code, _, err = run(
        "tune", "-c", str(short_config), "-o", str(tmp_path / "tuned.yaml"), "--results", str(tmp_path / "new.csv")
    )
    assert code == 2 and "exists" in err and (tmp_path / "tuned.yaml").read_text() == "mine\n"


@pytest.mark.parametrize("score, ok", [("nan", False), ("-1", False), ("inf", True), ("0.25", True)])
def test_a_results_row_with_a_score_no_candidate_can_have_is_refused(tmp_path, score, ok):
    import csv

    row = {k: lo * 1.0001 if lo > 0 else (lo + hi) / 2 for k, (lo, hi, _log) in SPACE.items()}
    path = tmp_path / "r.csv"
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, CSV_FIELDS)
        w.writeheader()
        w.writerow(
            {"candidate": 0, "score": score, **row, "aborted": 0, "rejected": 0, "wall_s": 1, "worst_corner": "x"}
        )
    if ok:  # inf is what a candidate the schema refused scores
        assert read_rows(path)[0][1] == float(score)
    else:
        with pytest.raises(ValueError, match="row 2 has score"):
            read_rows(path)


def test_the_score_counts_ratios_aborts_and_rejections():
    def trial(k, ratio, aborted=None, update="accepted"):
        return {
            "trial": k,
            "steps": [{"axis": "pitch", "t_s": 0, "ratio": ratio}],
            "aborted": aborted,
            "update": update,
        }

    assert score_results([trial(1, 3.0), trial(2, 1.0)], 2)[0] == 0.0  # at its goal (1.25) from trial 2 on
    assert score_results([trial(1, 1.0), trial(2, 2.5)], 2)[0] == pytest.approx(1.0)  # 2.5 / 1.25 − 1
    assert score_results([trial(1, 1.0, "fault")], 1)[0] >= 10
    assert score_results([trial(k, 1.0, update="rejected") for k in (1, 2, 3)], 1)[0] == pytest.approx(1.0)


def test_params_land_on_pair_elements():
    out = apply_params({"ilc": {"q_filter_s": [1.0, 2.0]}}, {"ilc.q_filter_s[1]": 0.3})
    assert out == {"ilc": {"q_filter_s": [1.0, 0.3]}}


def test_output_directories_are_checked_before_the_study(short_config, tmp_path):
    code, _, err = run(
        "tune", "-c", str(short_config), "-o", str(tmp_path / "no" / "t.yaml"), "--results", str(tmp_path / "r.csv")
    )
    assert code == 2 and "does not exist" in err and not (tmp_path / "r.csv").exists()


def test_parallel_candidates_are_in_flight_together_and_a_finished_one_is_replaced_at_once(short_config, tmp_path):
    from trms_rt.offline.tuning import Outcome, run_study

    base = yaml.safe_load(short_config.read_text())

    class Future:
        def __init__(self, task):
            self.task, self._done = task, False

        def done(self):
            return self._done

        def result(self):
            t = self.task  # a made-up score that depends on the candidate's settings: each is told its own
            return Outcome(t.candidate, t.corner, t.seed, sum(t.params.values()), 0, 0, {}, 0.0)

    class Pool:
        """Finishes the oldest candidate in flight at each wait, the others still running."""

        def __init__(self):
            self.futures: list[Future] = []
            self.in_flight_at_wait: list[list[int]] = []

        def submit(self, task):
            self.futures.append(Future(task))
            return self.futures[-1]

        def wait_first(self, futures):
            running = sorted({f.task.candidate for f in futures if not f.done()})
            self.in_flight_at_wait.append(running)
            for f in futures:
                f._done = f._done or f.task.candidate == running[0]

    pool = Pool()
    best, score, evaluated = run_study(
        base, ["nominal", "thrust x0.8"], [1], 2, 2, 5, tmp_path / "r.csv", pool, parallel=2
    )
    # no barrier: candidate 3 is asked while 2 still runs, and so on
    assert pool.in_flight_at_wait == [[1, 2], [2, 3], [3, 4], [4, 5], [5]] and evaluated == 5
    assert len(pool.futures) == 5 * 2  # every candidate on both plants, once
    rows = read_rows(tmp_path / "r.csv")
    assert len(rows) == 5 and all(s == pytest.approx(sum(p.values()), rel=1e-4) for p, s in rows)  # CSV: 6 digits
    assert score == pytest.approx(min(s for _, s in rows), rel=1e-4) and sum(best.values()) == pytest.approx(score)
    assert len({tuple(sorted(p.items())) for p, _ in rows}) == 5  # the constant liar keeps parallel asks apart


def test_the_study_plot_is_drawn_from_the_results_and_never_over_a_file(short_config, tmp_path):
    from trms_rt.offline.tune_plot import study_data

    png = tmp_path / "study"  # no suffix: matplotlib would have written study.png
    (tmp_path / "study.png").write_bytes(b"keep")
    code, out, err = tune(short_config, tmp_path, "--workers", "1", "--plot", str(png))
    assert code == 0, err
    assert f"wrote {png}" in out and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "study.png").read_bytes() == b"keep"
    d = study_data(tmp_path / "r.csv")
    scores = [s for _, s in read_rows(tmp_path / "r.csv")]
    assert d["scores"] == scores and d["best_so_far"][-1] == min(scores)
    assert all(a >= b for a, b in zip(d["best_so_far"], d["best_so_far"][1:]))
    assert set(d["position"]) == set(SPACE) and all(-1e-6 <= v <= 1 + 1e-6 for v in d["position"].values())
    size = png.stat().st_size
    code, _, err = tune(short_config, tmp_path, "--plot", str(png), out="other.yaml")
    assert code == 2 and "--plot" in err and "exists" in err and png.stat().st_size == size
    assert not (tmp_path / "other.yaml").exists()


def test_share_within_counts_scored_trials_and_unsettled_steps_as_misses():
    def trial(k, ratio):
        return {"trial": k, "steps": [{"axis": "pitch", "t_s": 15, "ratio": ratio}]}

    results = [trial(1, 9.0), trial(2, 1.2), trial(3, 1.6), trial(4, None), trial(5, 1.5)]
    assert share_within(results, 2) == {"pitch@15": pytest.approx(0.5)}  # 1.2 and 1.5 of 1.2, 1.6, none, 1.5
    assert share_within(results, 1, limit=10.0) == {"pitch@15": pytest.approx(0.8)}


def _results(path: Path, scores: list[str]) -> None:
    row = {k: lo * 1.0001 if lo > 0 else (lo + hi) / 2 for k, (lo, hi, _log) in SPACE.items()}
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, CSV_FIELDS)
        w.writeheader()
        for n, score in enumerate(scores, 1):
            w.writerow(
                {"candidate": n, "score": score, **row, "aborted": 0, "rejected": 0, "wall_s": 1, "worst_corner": "x"}
            )


def test_a_resumed_study_of_only_refused_candidates_writes_nothing(short_config, tmp_path):
    """A row scored inf (a candidate that did not run) was taken as the best and its settings written."""
    _results(tmp_path / "r.csv", ["inf", "inf"])
    code, _, err = tune(short_config, tmp_path, "--resume", budget=2)
    assert code == 2 and "no candidate of the study ran" in err and not (tmp_path / "tuned.yaml").exists()


def test_resuming_a_huge_results_file_holds_only_the_best_rows(tmp_path):
    """100 000 rows told to Optuna took 1.8 GB; the resume keeps the best RESUME_ROWS and counts the rest."""
    from trms_rt.offline.tuning import RESUME_ROWS, best_rows

    scores = [f"{(k * 7919) % 100_003 / 1000:.3f}" for k in range(20_000)]
    _results(tmp_path / "r.csv", scores)
    kept, total = best_rows(tmp_path / "r.csv")
    assert total == 20_000 and len(kept) == RESUME_ROWS
    assert sorted(s for _, s in kept) == sorted(float(s) for s in scores)[:RESUME_ROWS]
