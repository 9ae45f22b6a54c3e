"""The public Python API's one composed call: run trials offline or over a bus, as ``simulate`` does."""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from pathlib import Path

from trms_rt.config import Config, load_config
from trms_rt.planning.planner import planner_for
from trms_rt.runtime.trials import TrialResult, TrialRun, iterate_trials


def run_trials(
    cfg: Config | str | Path | Sequence[str | Path],
    trials: int = 10,
    seed: int | None = None,
    log: str | Path | None = None,
) -> list[TrialResult]:
    """Run ``trials`` trials with learning in between on the simulated rig and return their results.

    Parameters
    ----------
    cfg : Config, or a config file, or layers of them
    trials : int
        How many trials (each ``cfg.trial.duration_s`` long).
    seed : int, optional
        The plant's noise seed (default ``cfg.plant.seed``).
    log : path, optional
        Also log every cycle to this new MCAP file.

    Returns
    -------
    list of TrialResult
        One per trial, in order; ``result.as_dict()`` is what ``simulate --json`` prints.
    """
    if not isinstance(cfg, Config):
        cfg = load_config(cfg)
    from trms_rt.logs.recorder import Recorder

    recording = Recorder(Path(log), metadata={"config": cfg.source}) if log is not None else contextlib.nullcontext()
    with recording as recorder, planner_for(cfg) as planner:
        return list(iterate_trials(cfg, trials, TrialRun(seed=seed, recorder=recorder, planner=planner)))
