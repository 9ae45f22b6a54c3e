"""The benches measure the checkout they sit in, whatever ``trms_rt`` the interpreter would find first."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench"
STUDIES = BENCH.parent / "studies"
BENCHES = sorted(BENCH.glob("bench_*.py")) + sorted(p for p in STUDIES.glob("*.py") if not p.name.startswith("_"))


def imported_modules(path: Path) -> list[str]:
    out: list[str] = []
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.append(node.module)
    return out


@pytest.mark.parametrize("path", BENCHES, ids=lambda p: p.name)
def test_every_bench_puts_its_checkout_first_before_it_imports_the_project(path):
    mods = imported_modules(path)
    ours = [i for i, m in enumerate(mods) if m.split(".")[0] in ("trms_rt", "hil")]
    assert "_tree" in mods, f"{path.name} does not import bench/_tree.py"
    assert not ours or mods.index("_tree") < ours[0], f"{path.name} imports the project before bench/_tree.py"


def test_a_bench_runs_this_checkout_not_another_trms_rt_on_the_path(tmp_path):
    other = tmp_path / "trms_rt"
    other.mkdir()
    (other / "__init__.py").write_text("raise ImportError('the trms_rt of another checkout was imported')\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    res = subprocess.run(
        [sys.executable, str(BENCH / "bench_offline.py"), "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    assert "Offline speed" in res.stdout


@pytest.mark.parametrize(
    "argv, words",
    [
        (["replay.py", "-c", "missing.yaml"], "config file 'missing.yaml' not found"),
        (["replay.py", "--set", "settle_plan.bias_memory=7"], "settle_plan.bias_memory: 7 is out of range"),
    ],
)
def test_a_bad_config_or_setting_ends_a_bench_in_its_message_not_a_traceback(tmp_path, argv, words):
    res = subprocess.run(
        [sys.executable, str(STUDIES / argv[0]), *argv[1:]],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=BENCH.parent if "-c" not in argv else tmp_path,
    )
    assert res.returncode == 1 and "Traceback" not in res.stderr, res.stderr
    assert res.stderr.startswith(f"{argv[0]}: ") and words in res.stderr, res.stderr
