"""The control socket: owner/group permissions, requests queued for the loop, status answered."""

from __future__ import annotations

import stat

import pytest

from trms_rt.control_socket import ControlServer, ctl_request, default_socket_path
from trms_rt.errors import ControlSocketError


@pytest.fixture
def server(tmp_path):
    srv = ControlServer(tmp_path / "run" / "control.sock", 0o660, lambda: {"state": "idle", "trials_done": 4}).start()
    yield srv
    srv.close()


def test_permissions_are_owner_and_group_only(server):
    mode = stat.S_IMODE(server.path.stat().st_mode)
    assert mode == 0o660 and stat.S_ISSOCK(server.path.stat().st_mode)


def test_status_is_answered_and_commands_are_queued(server):
    assert ctl_request(server.path, {"cmd": "status"}) == {"ok": True, "status": {"state": "idle", "trials_done": 4}}
    assert ctl_request(server.path, {"cmd": "trials", "n": 3}) == {"ok": True, "queued": "trials"}
    assert ctl_request(server.path, {"cmd": "estop"})["ok"]
    assert list(server.commands) == [{"cmd": "trials", "n": 3}, {"cmd": "estop"}]


@pytest.mark.parametrize("req, text", [({"cmd": "fly"}, "unknown command"), ({"cmd": "trials", "n": 0}, ">= 1"),
                                       ({"cmd": "trials", "n": "3"}, "whole number")])
def test_bad_requests_are_refused_with_the_fix(server, req, text):
    reply = ctl_request(server.path, req)
    assert reply["ok"] is False and text in reply["error"]
    assert not server.commands


def test_no_server_names_the_fix(tmp_path):
    with pytest.raises(ControlSocketError, match="is `trms-rt serve` running"):
        ctl_request(tmp_path / "nothing.sock", {"cmd": "status"})


def test_a_stale_socket_is_replaced_but_a_regular_file_is_not(tmp_path):
    p = tmp_path / "c.sock"
    ControlServer(p, 0o600, dict).close()
    p.write_text("not a socket")
    with pytest.raises(ControlSocketError, match="not a socket"):
        ControlServer(p, 0o600, dict)


def test_default_path_follows_systemd_runtime_directory(monkeypatch):
    monkeypatch.setenv("RUNTIME_DIRECTORY", "/run/trms-rt")
    assert str(default_socket_path("")) == "/run/trms-rt/control.sock"
    assert str(default_socket_path("/tmp/x.sock")) == "/tmp/x.sock"
