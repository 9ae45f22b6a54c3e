"""The wheel carries what it needs: built, installed into a fresh venv, it runs from `/`."""

from __future__ import annotations

import site
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_a_wheel_in_a_fresh_venv_runs_simulate_and_hil_from_the_root_directory(tmp_path):
    try:
        import hatchling  # noqa: F401  (the build backend, to build without network)
    except ImportError:
        pytest.skip("the build backend `hatchling` is not installed: pip install -e '.[test]' brings it")
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(dist), str(ROOT)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    whl = next(dist.glob("trms_rt-*.whl"))
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(system_site_packages=False, with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    _borrow_dependencies_of_this_interpreter(py)
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", str(whl)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    where = subprocess.run(
        [str(py), "-c", "import trms_rt; print(trms_rt.__file__)"], cwd="/", capture_output=True, text=True, timeout=60
    )
    assert str(env_dir) in where.stdout, where.stdout + where.stderr  # the wheel, not this source tree
    exe = env_dir / "bin" / "trms-rt"
    sim = subprocess.run([str(exe), "simulate", "-n", "1"], cwd="/", capture_output=True, text=True, timeout=120)
    assert sim.returncode == 0 and "1 trial(s)" in sim.stdout, sim.stderr
    hil = subprocess.run([str(exe), "hil", "-n", "1"], cwd="/", capture_output=True, text=True, timeout=300)
    assert hil.returncode == 0 and "over remote:ws://127.0.0.1:" in hil.stdout, hil.stderr[-2000:]
    no_tooling = subprocess.run([str(py), "-c", "import hil"], cwd="/", capture_output=True, text=True, timeout=60)
    assert no_tooling.returncode != 0  # the repository's hil/ is not installed


def _borrow_dependencies_of_this_interpreter(py: Path) -> None:
    """Put the site directories of the interpreter running the tests (a venv's or the base's) on ``py``'s path.

    They are added as plain path entries (a .pth line), so their own .pth files, among them this checkout's
    editable install, are not run: ``import trms_rt`` finds the wheel, the dependencies come from wherever the
    test run got them, never from the base interpreter behind a venv.
    """
    out = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        check=True,
        capture_output=True,
        text=True,
        timeout=60,
    )
    ours = [*site.getsitepackages(), *([site.getusersitepackages()] if site.ENABLE_USER_SITE else [])]
    dirs = [d for d in dict.fromkeys(ours) if Path(d).is_dir()]
    (Path(out.stdout.strip()) / "_borrowed_dependencies.pth").write_text("".join(d + "\n" for d in dirs))
