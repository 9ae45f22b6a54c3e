"""The shipped systemd units: `systemd-analyze verify` is silent and the service's exposure is ≤ 1.5."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ANALYZE = shutil.which("systemd-analyze")
pytestmark = pytest.mark.skipif(
    ANALYZE is None, reason="systemd-analyze not installed (Debian: apt-get install systemd)"
)


def installed_copy(tmp_path: Path, name: str) -> Path:
    """The unit as installed: ExecStart points at this machine's trms-rt (verify checks the binary exists)."""
    exe = shutil.which("trms-rt")
    assert exe, "trms-rt console script not on PATH; pip install -e ."
    text = (ROOT / "systemd" / name).read_text().replace("/opt/trms-rt/venv/bin/trms-rt", exe)
    out = tmp_path / name
    out.write_text(text)
    return out


@pytest.mark.parametrize("name", ["trms-rt.service", "trms-vcan.service"])
def test_verify_prints_nothing(tmp_path, name):
    unit = installed_copy(tmp_path, name)
    res = subprocess.run([ANALYZE, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stderr == "", res.stderr


def test_service_exposure_is_at_most_1_5(tmp_path):
    unit = installed_copy(tmp_path, "trms-rt.service")
    res = subprocess.run([ANALYZE, "security", "--offline=true", str(unit)], capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for trms-rt\.service: (\d+\.\d+)", res.stdout)
    assert m, res.stdout[-2000:] + res.stderr
    print(f"exposure {m.group(1)}")
    assert float(m.group(1)) <= 1.5


def test_service_unit_has_what_the_daemon_relies_on():
    text = (ROOT / "systemd" / "trms-rt.service").read_text()
    keys = dict(re.findall(r"^(\w+)=(.*)$", text, flags=re.M))
    assert keys["Type"] == "notify" and keys["WatchdogSec"] and keys["Restart"] == "on-failure"
    assert keys["StateDirectory"] == keys["LogsDirectory"] == keys["RuntimeDirectory"] == "trms-rt"
    assert "AF_CAN" in keys["RestrictAddressFamilies"] and "AF_UNIX" in keys["RestrictAddressFamilies"]
    assert int(keys["LimitRTPRIO"]) >= 80  # config loop.sched_priority default
    from trms_rt.logs import live_gate
    from trms_rt.service import control_socket

    assert int(keys["LimitNOFILE"]) >= 4 * (
        control_socket.MAX_CLIENTS + live_gate.MAX_CLIENTS
    )  # the caps bite long before EMFILE
    assert keys["User"] == "trms-rt" and "serve" in keys["ExecStart"]
    assert "StartLimitBurst" in text and "ProtectSystem=strict" in text and "NoNewPrivileges=yes" in text
