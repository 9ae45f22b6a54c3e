"""sd_notify over a local datagram socket standing in for NOTIFY_SOCKET."""

from __future__ import annotations

import os
import socket

import pytest

from trms_rt.service.notify import Notifier


def listener(path):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(path))
    s.settimeout(2.0)
    return s


def test_ready_status_and_watchdog_datagrams(tmp_path):
    sock = listener(tmp_path / "notify")
    n = Notifier(
        {"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())}
    )
    assert n.enabled and n.watchdog_period_ns == 2_000_000_000  # ping at half the timeout
    assert n.notify(READY=1, STATUS="idle")
    assert sock.recv(4096) == b"READY=1\nSTATUS=idle"
    n.notify(WATCHDOG=1)
    assert sock.recv(4096) == b"WATCHDOG=1"
    assert n.sent == 2
    n.close()
    sock.close()


def test_abstract_socket_address(tmp_path):
    name = f"trms-rt-test-{os.getpid()}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(2.0)
    n = Notifier({"NOTIFY_SOCKET": "@" + name})
    n.notify(STOPPING=1)
    assert s.recv(100) == b"STOPPING=1"
    s.close()


def test_without_notify_socket_everything_is_a_no_op():
    n = Notifier({})
    assert not n.enabled and n.watchdog_period_ns == 0 and n.notify(READY=1) is False


def test_watchdog_for_another_pid_is_ignored(tmp_path):
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "x"), "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"})
    assert n.watchdog_period_ns == 0


def test_a_vanished_socket_is_counted_not_raised(tmp_path):
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert n.notify(WATCHDOG=1) is False and n.failed == 1


@pytest.mark.parametrize("value", ["abc", "-5", "1e6", "99999999999999999999999", " 5"])
def test_a_watchdog_interval_that_is_not_whole_microseconds_means_no_watchdog(value, caplog):
    n = Notifier({"WATCHDOG_USEC": value})
    assert n.watchdog_usec == 0 and n.watchdog_period_ns == 0
    assert "WATCHDOG_USEC" in caplog.text
