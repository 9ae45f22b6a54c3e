"""`trms-rt evaluate`: a config over plant variants x seeds, the same table on a local pool and on Dask."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
import yaml

from trms_rt.cli import main
from trms_rt.config import load_config
from trms_rt.offline.variants import GROUPS, PLANTS, plant_names

ROOT = Path(__file__).resolve().parents[2]


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), out, err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def short_config(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("eval")
    p = d / "short.yaml"
    p.write_text(
        yaml.safe_dump({"trial": {"duration_s": 8.0, "step_bounds": [{"t_s": 0, "axis": "pitch", "bound_s": 4.4}]}})
    )
    return p


def test_every_plant_variant_is_a_valid_overlay_that_changes_the_rig():
    base = load_config(ROOT / "config" / "trms.yaml")
    for name, overlay in PLANTS.items():
        path = Path("/tmp") / "unused"  # validated as a mapping, not a file
        del path
        from trms_rt.config import as_mapping, validate
        from trms_rt.offline.tuning import merge

        cfg, errors = validate(merge(as_mapping(base), overlay))
        assert not errors, (name, errors)
        assert (cfg.plant == base.plant) == (name == "nominal"), name
    assert set(GROUPS["all"]) == set(PLANTS) and plant_names("nominal,motor lag 30 ms") == [
        "nominal",
        "motor lag 30 ms",
    ]
    with pytest.raises(ValueError, match="unknown plant"):
        plant_names("nominal,no such rig")


def test_evaluate_prints_a_row_per_plant_and_the_same_table_on_dask(short_config):
    args = ("evaluate", "-c", str(ROOT / "config" / "trms.yaml"), "-c", str(short_config))
    args += ("--plants", "nominal,motor lag 30 ms", "--seeds", "2", "--trials", "2", "--score-from", "2", "--json")
    code, out, err = run(*args, "--workers", "2")
    assert code == 0, err
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["plant"] for r in rows] == ["nominal", "motor lag 30 ms"] and all(r["seeds"] == 2 for r in rows)
    assert all("pitch@0" in r["median_ratio"] and 0 <= r["share_within"]["pitch@0"] <= 1 for r in rows)
    distributed = pytest.importorskip(
        "distributed", reason="dask.distributed is not installed (pip install 'trms-rt[tune]')"
    )
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1"
    ) as cluster:
        code, dask_out, err = run(*args, "--scheduler", cluster.scheduler_address)
    assert code == 0, err
    strip = lambda text: [{k: v for k, v in json.loads(line).items() if k != "wall_s"} for line in text.splitlines()]
    assert strip(dask_out) == strip(out)  # the same runs, whatever runs them


def test_evaluate_refuses_an_unknown_plant_with_the_list(short_config):
    code, _, err = run(
        "evaluate", "-c", str(short_config), "--plants", "mars", "--seeds", "1", "--trials", "1", "--score-from", "1"
    )
    assert code == 2 and "unknown plant" in err and "motor lag 30 ms" in err and "structural" in err
