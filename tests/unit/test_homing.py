"""Homing before a trial: the feedforward it follows, the main rotor's cap, and trials that start homed."""

from __future__ import annotations

import numpy as np

from trms_rt.control.model import derive_parameters, gravity_torque, thrust_inverse_rad_s
from trms_rt.offline.logtools import CycleCheck
from trms_rt.runtime.homing import home_feedforward
from trms_rt.runtime.trials import TrialRun, iterate_trials
from trms_rt.service.store import config_fingerprint

G1, G2 = (1.1, 2.1), (1.9, 4.9)


def test_feedforward_starts_and_ends_at_rest():
    start, pose = (0.1, -0.6), (0.4, -0.5)
    assert np.allclose(home_feedforward(start, pose, 0.0, 3.0, G1, G2), [G1[0] * 0.1, G1[1] * -0.6])
    assert np.allclose(home_feedforward(start, pose, 3.0, 3.0, G1, G2), [G1[0] * 0.4, G1[1] * -0.5])
    assert np.allclose(home_feedforward(start, pose, 99.0, 3.0, G1, G2), [G1[0] * 0.4, G1[1] * -0.5])
    # continuous through the move (no step in μ that the inner loop would turn into a torque kick)
    mus = np.array([home_feedforward(start, pose, t, 3.0, G1, G2) for t in np.arange(0, 3.2, 0.01)])
    assert np.max(np.abs(np.diff(mus, axis=0))) < 0.02


def test_feedforward_without_a_move_holds_the_pose():
    assert home_feedforward((0.0, 0.0), (0.4, -0.5), 0.0, 0.0, G1, G2) == (G1[0] * 0.4, G1[1] * -0.5)


def test_a_homed_trial_starts_held_at_its_pose_with_the_main_rotor_spinning(make_config, memory_recorder):
    cfg = make_config(
        {
            "home": {"max_s": 30.0, "band_rad": [0.02, 0.02], "settle_s": 0.5},
            "trial": {"duration_s": 2, "step_bounds": []},
        }
    )
    log = memory_recorder()
    (r,) = list(iterate_trials(cfg, 1, TrialRun(recorder=log)))
    assert r.aborted is None
    homed = [d for n, d in log.events if n == "homed"]
    assert len(homed) == 1 and homed[0]["cycles"] > 50
    samples = [c.sample for _, c in log.cycles]
    n = homed[0]["cycles"]
    assert samples[:n] == list(range(-n, 0)) and samples[n] == 0  # homing first, then the trial from 0
    times = [t for t, _ in log.cycles]
    assert times == sorted(times)
    first = log.cycles[n][1]
    pose = cfg.trial.initial_angles_rad
    assert abs(first.yaw_rad - pose[0]) <= 0.02 and abs(first.pitch_rad - pose[1]) <= 0.02
    p = derive_parameters(cfg.plant)
    hover = thrust_inverse_rad_s(gravity_torque(p, pose[1]) / p.l_m, p.main.thrust_pos, p.main.thrust_neg)
    assert first.omega_main_rad_s > 0.7 * hover  # not the stopped rotors of a reset pose
    chk = CycleCheck()
    for _, c in log.cycles:
        chk.add(c._asdict())
    assert chk.all_problems() == []


def test_homing_that_does_not_settle_starts_the_trial_anyway_and_says_so(make_config, memory_recorder):
    cfg = make_config(
        {
            "home": {"max_s": 1.0, "band_rad": [1e-6, 1e-6], "settle_s": 0.5},
            "trial": {"duration_s": 2, "step_bounds": []},
        }
    )
    log = memory_recorder()
    results = list(iterate_trials(cfg, 2, TrialRun(recorder=log)))
    assert [r.aborted for r in results] == [None, None]
    unsettled = [d for n, d in log.events if n == "homing_unsettled"]
    assert len(unsettled) == 2 and all(d["cycles"] == 100 for d in unsettled)
    assert not [n for n, _ in log.events if n == "homed"]


def test_fingerprint_moves_only_when_homing_is_on(make_config):
    off, on = make_config(), make_config({"home": {"max_s": 10.0}})
    assert config_fingerprint(off) == config_fingerprint(make_config({"home": {"move_s": 5.0}}))
    assert config_fingerprint(on) != config_fingerprint(off)


def test_an_estop_while_homing_is_zero_volts_at_once(make_config):
    import collections
    import io

    from trms_rt.backends.sim import SimBackend
    from trms_rt.runtime.loop import FixedRateLoop, OverrunPolicy, SimClock
    from trms_rt.service.control_socket import Command, ControlRequest
    from trms_rt.service.session import Session

    cfg = make_config(
        {
            "home": {"max_s": 30.0},
            "trial": {"duration_s": 2.0, "step_bounds": []},
            "loop": {"pause_s": 0.2, "safe_stop_ramp_s": 0.1, "warmup_s": 0.0},
        }
    )

    class Backend(SimBackend):
        def __init__(self, cfg):
            super().__init__(cfg)
            self.log = []

        def write(self, cycle, command):
            self.log.append("cmd")
            super().write(cycle, command)

        def idle(self, cycle):
            self.log.append("idle")
            super().write(cycle, (0.0, 0.0))

    class Commands:
        def __init__(self):
            self.commands = collections.deque()

    ctl, be = Commands(), Backend(cfg)
    s = Session(cfg, be, io.StringIO(), control=ctl)
    s.loop = FixedRateLoop(cfg.control.sample_time_s, SimClock(), OverrunPolicy(5, 1.0, 1.0))
    real, armed = s.supervise, []

    def supervise(c, err):
        if c >= 0:
            armed.append(c)
            if len(armed) == 30:  # homing: the trial's sample 0 is still to come
                ctl.commands.append(ControlRequest(Command.ESTOP))
        return real(c, err)

    s.supervise = supervise
    r = s.run_batch(3)
    assert len(r) == 1 and "e-stop" in r[0].aborted and "homing" in r[0].aborted
    assert be.log[:30] == ["cmd"] * 30 and be.log[30] == "idle"  # no ramp, disarmed in the next cycle
