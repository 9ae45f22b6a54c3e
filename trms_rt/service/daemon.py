"""The daemon behind ``trms-rt serve``: control socket, log, bus, real-time setup and session, wired.

The CLI checks the paths, takes the instance lock and hands over a :class:`DaemonSetup`; this
module builds the parts in the order the real-time loop needs (helper threads before
SCHED_FIFO), serves until SIGTERM/SIGINT or ``ctl shutdown``, and takes them down again in
reverse order, the log finished and the feedforward saved whatever went wrong.
"""

from __future__ import annotations

import contextlib
import json
import logging
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, TextIO

from trms_rt.config import Config
from trms_rt.runtime.stops import SessionState

log = logging.getLogger(__name__)


class LiveHooks(NamedTuple):
    """What a live view of the daemon may read and do (all safe before the session exists)."""

    status: Callable[[], dict]  # the session's status, or "starting"
    submit: Callable[[dict], str | None]  # a control request, as `trms-rt ctl` sends it; None or the error
    apply: Callable[[dict], str | None]  # queue setting changes; None or why not
    settable: frozenset[str]  # the settings a client may change


@dataclass(frozen=True)
class DaemonSetup:
    """Everything the daemon needs from its command line, checked by the caller.

    ``open_recorder`` starts the log on a path; ``live`` (None: no live view) wraps that
    recorder in a live view given the hooks, as a context manager yielding the wrapped recorder.
    """

    cfg: Config
    socket_path: Path
    state_dir: Path
    log_dir: Path
    err: TextIO
    open_recorder: Callable[[Path], Any]
    live: Callable[[Any, LiveHooks], contextlib.AbstractContextManager[Any]] | None = None


def new_log_path(log_dir: Path) -> Path:
    """``trms-YYYYmmddTHHMMSS.mcap`` in ``log_dir``, never an existing file's name (restarts in one second)."""
    stamp = time.strftime("trms-%Y%m%dT%H%M%S")
    path, k = log_dir / f"{stamp}.mcap", 1
    while path.exists():
        path, k = log_dir / f"{stamp}-{k}.mcap", k + 1
    return path


def run_daemon(setup: DaemonSetup) -> int:
    """Serve until told to stop; 0 after a clean stop (the feedforward saved, the log finished)."""
    from trms_rt.logs.recorder import log_summary
    from trms_rt.service.control_socket import ControlServer
    from trms_rt.service.notify import Notifier
    from trms_rt.service.session import LIVE_SETTINGS, Session, connect_realtime, initial_feedforward_for

    cfg, err = setup.cfg, setup.err
    state_file = setup.state_dir / "feedforward.json"
    notifier = Notifier()
    ff, msg, learned, _ = initial_feedforward_for(cfg, state_file, move_aside=True)
    log.info("trms-rt serve: %s", msg)
    # helper threads first: they must not inherit SCHED_FIFO
    log_path = new_log_path(setup.log_dir)
    base_recorder = recorder = setup.open_recorder(log_path)
    session: Session | None = None

    def status() -> dict:
        return session.status() if session else {"state": SessionState.STARTING}

    control = ControlServer(
        setup.socket_path,
        int(cfg.service.socket_mode, 8),
        status,
        lambda req: session.refuse(req) if session else "starting up; try again",
    ).start()

    def submit(request: dict) -> str | None:
        answer = control.handle_request(json.dumps(request).encode())  # the same path as `trms-rt ctl`
        return None if answer.get("ok") else str(answer.get("error"))

    hooks = LiveHooks(
        status,
        submit,
        lambda changes: session.request_settings(changes) if session else "starting up; try again",
        LIVE_SETTINGS,
    )
    live = contextlib.ExitStack()
    backend = None
    try:
        if setup.live is not None:  # its threads start here: SCHED_OTHER
            recorder = live.enter_context(setup.live(base_recorder, hooks))
        notifier.notify(STATUS=f"waiting for the I/O node on {cfg.bus.interface}:{cfg.bus.channel}")
        backend, rt = connect_realtime(cfg)
        session = Session(
            cfg,
            backend,
            err,
            recorder=recorder,
            notifier=notifier,
            control=control,
            feedforward=ff,
            state_file=state_file,
            trials_learned=learned,
        )
        session.messages.append(msg)
        session.install_signal_handlers(signal.SIGTERM, signal.SIGINT)
        recorder.event(time.time_ns(), "service_start", resume=msg, realtime=rt.as_dict(), log=str(log_path))
        log.info("trms-rt serve: ready; control socket %s, log %s, state %s", control.path, log_path, state_file)
        try:
            session.serve_forever()
        finally:
            session.shutdown()
            rt.release()
    finally:
        control.close()
        if backend is not None:
            backend.close()
        live.close()
        err.write(f"trms-rt serve: {log_summary(log_path, base_recorder.close())}\n")
        notifier.close()
    err.write(
        f"trms-rt serve: stopped ({session.terminating if session else 'error'}); feedforward saved to {state_file}\n"
    )
    return 0
