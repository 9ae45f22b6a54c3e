"""Session on a simulated clock and the in-process plant: watchdog, commands, signals, saving."""

from __future__ import annotations

import collections
import dataclasses
import io
import signal

import numpy as np
import pytest

from trms_rt.backends.sim import SimBackend
from trms_rt.runtime.loop import FixedRateLoop, OverrunPolicy, SimClock
from trms_rt.service.control_socket import Command, ControlRequest
from trms_rt.service.session import Session, initial_feedforward_for


class FakeNotifier:
    enabled = True

    def __init__(self, watchdog_period_ns: int = 0) -> None:
        self.watchdog_period_ns = watchdog_period_ns
        self.sent: list[dict] = []

    def notify(self, **fields) -> bool:
        self.sent.append(fields)
        return True


class Commands:
    def __init__(self) -> None:
        import collections

        self.commands = collections.deque()


class RecordingBackend(SimBackend):
    """The plant, remembering every command and idle cycle."""

    def __init__(self, cfg) -> None:
        super().__init__(cfg)
        self.log: list[tuple[str, tuple[float, float]]] = []

    def write(self, cycle, command):
        self.log.append(("cmd", tuple(command)))
        super().write(cycle, command)

    def idle(self, cycle):
        self.log.append(("idle", (0.0, 0.0)))
        super().write(cycle, (0.0, 0.0))


@pytest.fixture
def short_config(make_config):
    # 2 s from rest is mostly the spin-up, with the tail saturated: learn from it anyway
    # the batch test below checks the warm-up; the others count cycles from the first trial
    return make_config(
        {
            "trial": {"duration_s": 2.0, "step_bounds": []},
            "ilc": {"max_saturation_share": 1.0},
            "loop": {"pause_s": 0.2, "safe_stop_ramp_s": 0.1, "warmup_s": 0.0},
        }
    )


def make_session(cfg, tmp_path=None, notifier=None, control=None):
    be = RecordingBackend(cfg)
    s = Session(
        cfg,
        be,
        io.StringIO(),
        notifier=notifier,
        control=control,
        state_file=None if tmp_path is None else tmp_path / "ff.json",
    )
    s.loop = FixedRateLoop(cfg.control.sample_time_s, SimClock(), OverrunPolicy(5, 1.0, 1.0))
    return s, be


def test_a_batch_runs_pauses_disarmed_and_saves_after_each_update(short_config, tmp_path):
    cfg = dataclasses.replace(short_config, loop=dataclasses.replace(short_config.loop, warmup_s=0.1))
    s, be = make_session(cfg, tmp_path)
    results = s.run_batch(2)
    assert [r.trial for r in results] == [1, 2] and all(r.aborted is None and r.overruns == 0 for r in results)
    kinds = [k for k, _ in be.log]
    # 10 disarmed warm-up cycles (0.1 s), 200 commands, disarm, 20 idle pause cycles (0.2 s),
    # 200 commands, disarm, final disarm
    assert kinds[:10] == ["idle"] * 10 and kinds[10] == "cmd"
    kinds = kinds[10:]
    assert kinds.count("cmd") == 400 and kinds[200] == "idle" and kinds[200:221] == ["idle"] * 21
    assert s.loop.cycles == 10 + 200 + 20 + 200
    mu, msg, n, _problem = initial_feedforward_for(short_config, tmp_path / "ff.json")
    assert mu is not None and n == s.trials_learned == 2 and np.array_equal(mu, s.feedforward)
    s2, _ = make_session(short_config)
    s2.feedforward = mu
    r3 = s2.run_batch(1)[0]
    assert r3.rms_rad != results[0].rms_rad  # it really ran with the learned μ


def test_watchdog_pings_only_while_deadlines_are_met(short_config):
    n = FakeNotifier(watchdog_period_ns=100_000_000)  # every 0.1 s
    s, _ = make_session(short_config, notifier=n)
    s.loop.start()
    for i in range(100):  # 1 s of cycles meeting their deadlines
        s.loop.wait()
        s.loop.done()
        s.supervise(i, (0.0, 0.0))
    ok_pings = sum("WATCHDOG" in m for m in n.sent)
    assert 9 <= ok_pings <= 11
    for i in range(100, 150):  # every cycle overruns: the loop is starving
        s.loop.wait()
        s.loop.clock.advance(15_000_000)
        s.loop.done()
        s.supervise(i, (0.0, 0.0))
    assert sum("WATCHDOG" in m for m in n.sent) == ok_pings  # systemd will see the watchdog expire


def at_cycle(session: Session, cycle: int, action) -> None:
    """Run ``action()`` when the trial reaches ``cycle``, just before the session supervises it."""
    real = session.supervise

    def supervise(c, err):
        if c == cycle:
            action()
        return real(c, err)

    session.supervise = supervise


def test_estop_ends_the_trial_at_zero_volts_at_once(short_config):
    ctl = Commands()
    s, be = make_session(short_config, control=ctl)
    at_cycle(s, 50, lambda: ctl.commands.append(ControlRequest(Command.ESTOP)))
    r = s.run_batch(3)
    assert len(r) == 1 and "e-stop" in r[0].aborted and r[0].update.accepted is False
    kinds = [k for k, _ in be.log]
    assert kinds[:51] == ["cmd"] * 51 and kinds[51] == "idle"  # no ramp: disarmed at 0 V in the next cycle
    assert be.log[50][1] != (0.0, 0.0)


def test_stop_ramps_down_and_sigterm_stops_the_batch(short_config):
    s, be = make_session(short_config, control=Commands())
    at_cycle(s, 80, lambda: s._on_signal(signal.SIGTERM, None))
    r = s.run_batch(3)
    assert len(r) == 1 and r[0].aborted.startswith("safe stop") and "SIGTERM" in r[0].aborted
    cmds = [c for k, c in be.log if k == "cmd"]
    ramp = cmds[81:]
    assert len(ramp) == 10  # safe_stop_ramp_s 0.1 s = 10 cycles down to 0 V, then disarmed
    assert be.log[[k for k, _ in be.log].index("idle") - 1][1] == (0.0, 0.0)
    main = [abs(c[1]) for c in ramp]
    assert all(a >= b for a, b in zip(main, main[1:])) and main[-1] == 0.0


def test_idle_stop_drops_pending_trials(short_config):
    ctl = Commands()
    s, _ = make_session(short_config, control=ctl)
    ctl.commands.extend([ControlRequest(Command.TRIALS, 4), ControlRequest(Command.STOP)])
    assert s.supervise(-1, (0.0, 0.0)) is None and s.pending_trials == 0
    ctl.commands.append(ControlRequest(Command.TRIALS, 2))
    s.supervise(-1, (0.0, 0.0))
    assert s.pending_trials == 2 and s.status()["pending_trials"] == 2


def test_live_settings_are_validated_queued_and_used_from_the_next_batch(short_config):
    s, _ = make_session(short_config)
    assert "voltage_limit_V" in s.request_settings({"control.actuator.voltage_limit_V": 24})
    assert "out of range" in s.request_settings({"ilc.change_weight": [-1.0, 1.0]})
    assert s._settings_queue == collections.deque() and s.cfg is short_config  # nothing queued
    assert s.request_settings({"ilc.change_weight": [0.5, 0.5]}) is None
    assert s.request_settings({"loop.pause_s": 0.3}) is None  # builds on the first request
    assert s.cfg is short_config  # queued: the loop applies it between cycles
    s.supervise(-1, (0.0, 0.0))
    assert s.cfg.ilc.change_weight == (0.5, 0.5) and s.cfg.loop.pause_s == 0.3
    assert s.status()["settings_changed"] == {"ilc.change_weight": [0.5, 0.5], "loop.pause_s": 0.3}
    assert s.fingerprint == Session(short_config, s.backend, io.StringIO()).fingerprint  # μ keeps its meaning
    r = s.run_batch(2)
    assert s.loop.cycles == 200 + 30 + 200  # the new pause (0.3 s) between the two trials, not 0.2 s
    assert [x.trial for x in r] == [1, 2]
