"""``trms-rt run``, ``trms-rt serve`` and ``trms-rt ctl``: the real-time commands."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
from pathlib import Path
from typing import TextIO

from trms_rt.cli.common import (
    TRIALS,
    add_live_args,
    bus_overrides,
    config_arg,
    live_view,
    optional_recorder,
    path_arg,
    start_recorder,
    table_header,
    table_row,
    text_arg,
    with_log_status,
)
from trms_rt.errors import ConfigError
from trms_rt.service.control_socket import Command

log = logging.getLogger(__name__)

RUN_HELP = """\
Run N trials in the foreground against the configured bus (the rig's I/O node, or an
emulator: `trms-rt emulate -c FILE --mode realtime`), on the real-time loop at the
configured rate: arm, trial, pause (0 V, node disarmed, ILC update), next trial. A live
progress line shows the trial, time, error and overruns; the per-trial table follows.
Ctrl-C (or SIGTERM) is a safe stop: the voltages ramp to 0 within loop.safe_stop_ramp_s.
Exit code 0, or 1 if a trial was stopped by a safeguard."""

SERVE_HELP = """\
The daemon (systemd Type=notify): connects to the bus, waits for the node, resumes the
saved feedforward if it was learned with this config, then idles (disarmed, 0 V, bus
alive) until `trms-rt ctl trials N`. READY=1 once the node is up; STATUS lines; WATCHDOG=1
from the loop itself, only while it meets its deadlines (WATCHDOG_USEC). SIGTERM: safe
stop, 0 V, the feedforward saved atomically, the log finished, exit 0."""


def add_parsers(sub) -> None:
    """Add run/serve/ctl to the ``trms-rt`` sub-command parser."""
    run = sub.add_parser(
        "run",
        help="N trials in real time against the configured bus (foreground)",
        description=RUN_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    config_arg(run)
    run.add_argument("--trials", type=TRIALS, default=1, help="number of trials (default 1)")
    run.add_argument("--log", type=path_arg, metavar="FILE.mcap", help="log every cycle, summaries and events to MCAP")
    run.add_argument("--json", action="store_true", help="one JSON object per trial on stdout instead of the table")
    add_live_args(run)
    run.add_argument("--no-progress", action="store_true", help="no live progress line on stderr")
    run.add_argument("--channel", type=text_arg, help="override bus.channel")
    run.add_argument("--interface", type=text_arg, help="override bus.interface")
    run.add_argument(
        "--resume",
        type=path_arg,
        metavar="FEEDFORWARD.json",
        help="start from a feedforward saved by `serve` (checked against this config)",
    )

    srv = sub.add_parser(
        "serve",
        help="the daemon: real-time loop, control socket, systemd notify",
        description=SERVE_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    config_arg(srv)
    srv.add_argument("--channel", type=text_arg, help="override bus.channel")
    srv.add_argument("--interface", type=text_arg, help="override bus.interface")
    add_live_args(srv)

    ctl = sub.add_parser(
        "ctl",
        help="ask the running service: status, trials N, stop, estop",
        description="Talk to `trms-rt serve` over its control socket. stop = safe stop "
        "(ramp to 0 V) and drop queued trials; estop = 0 V at once; rearm = "
        "clear a fault (the service refuses trials until then).",
    )
    ctl.add_argument("action", choices=[c.value for c in Command])
    ctl.add_argument("n", nargs="?", type=TRIALS, help="with `trials`: how many (1..100000)")
    config_arg(ctl, default=[], help_text="config whose service.control_socket to use (again for overlays)")
    ctl.add_argument(
        "--socket",
        type=path_arg,
        help="control socket path (default: from the config, "
        "$RUNTIME_DIRECTORY/control.sock, or /run/trms-rt/control.sock)",
    )
    ctl.add_argument("--json", action="store_true", help="print the raw JSON answer")


def _cfg(args):
    from trms_rt.config import load_config

    return bus_overrides(load_config(args.config), args)


def cmd_run(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.service.session import Session, connect_realtime, initial_feedforward_for, stderr_is_tty

    cfg = _cfg(args)
    ff, learned = None, 0
    if args.resume is not None:
        ff, msg, learned, problem = initial_feedforward_for(cfg, args.resume)
        if ff is None:  # asked for by name: the rig must not quietly start afresh instead
            raise ConfigError(
                f"--resume {args.resume}: {problem}; give a feedforward.json that serve or run saved "
                "with this config, or leave out --resume to start afresh"
            )
        err.write(f"trms-rt run: {msg}\n")
    with (
        optional_recorder(cfg, args.log, err, realtime=True) as logger,
        live_view(args, logger, err, cfg=cfg) as recorder,
    ):  # writer and live threads before the RT setup
        backend, rt = connect_realtime(cfg)
        session = Session(
            cfg,
            backend,
            err,
            recorder=recorder,
            feedforward=ff,
            trials_learned=learned,
            progress=not args.no_progress and stderr_is_tty(err),
        )
        session.install_signal_handlers(signal.SIGINT, signal.SIGTERM)
        try:
            results = session.run_batch(args.trials, out, args.json)
        finally:
            session.shutdown()
            backend.close()
            rt.release()
            signal.signal(signal.SIGINT, signal.default_int_handler)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
    st = session.loop.stats()
    if not args.json and results:
        out.write(table_header(results[0]) + "  overruns\n")
        for r in results:
            out.write(table_row(r) + f"  {r.overruns:8d}\n")
    err.write(
        f"loop {st['rate_hz']:g} Hz: {st['cycles']} cycles, {st['overruns']} overruns; wake latency p50 "
        f"{st['wake_latency_us']['p50']:.0f} µs p99 {st['wake_latency_us']['p99']:.0f} µs; compute p99 "
        f"{st['compute_us']['p99']:.0f} µs wall, {st['compute_cpu_us']['p99']:.0f} µs CPU (the difference: time the "
        "thread did not run)\n"
    )
    problems = backend.problems()
    err.write("bus: " + (", ".join(f"{k} {v}" for k, v in sorted(problems.items())) or "no frame problems") + "\n")
    if session.terminating:
        err.write(f"trms-rt run: stopped by {session.terminating} after {len(results)} trial(s)\n")
    if session.fault:
        log.error("trms-rt run: FAULT: %s", session.fault)
    return with_log_status(1 if session.fault or any(r.aborted for r in results) else 0, logger)


def cmd_serve(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.service.control_socket import InstanceLock, default_socket_path

    cfg = _cfg(args)
    svc = cfg.service
    socket_path = default_socket_path(svc.control_socket)
    state_dir, log_dir = _service_dirs(cfg, socket_path)
    lock = InstanceLock(socket_path)  # before anything a running instance owns: socket, state, bus
    try:
        return _serve_locked(cfg, socket_path, state_dir, log_dir, err, args)
    finally:
        lock.release()


UNIX_PATH_MAX = 107  # bytes of a Unix socket path (sun_path is 108 with its NUL)


def _service_dirs(cfg, socket_path: Path) -> tuple[Path, Path]:
    """The service's state and log directories, made, with them and the socket path checked first.

    Before the lock, the bus or a rotor: a path the service cannot use is named by its key.
    """
    from trms_rt.service.control_socket import service_dir

    svc = cfg.service
    where = "service.control_socket" if svc.control_socket else "$RUNTIME_DIRECTORY/control.sock"
    if len(os.fsencode(socket_path)) > UNIX_PATH_MAX:
        raise ConfigError(
            f"{where}: {str(socket_path)[:60]}... is {len(os.fsencode(socket_path))} bytes; a Unix socket "
            f"path is at most {UNIX_PATH_MAX}: choose a shorter one (the default is /run/trms-rt/control.sock)"
        )
    dirs = []
    for key, env, fallback in (("state_dir", "STATE_DIRECTORY", "state"), ("log_dir", "LOGS_DIRECTORY", "logs")):
        d = service_dir(getattr(svc, key), env, fallback)
        name = f"service.{key}" if getattr(svc, key) else f"${env} (or ./{fallback})"
        if d.exists() and not d.is_dir():
            raise ConfigError(f"{name}: {d} exists and is not a directory; give a directory")
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(
                f"{name}: {d} cannot be created ({exc.strerror or exc}); give a writable directory"
            ) from None
        if not os.access(d, os.W_OK | os.X_OK):
            raise ConfigError(f"{name}: {d} is not writable by this user; give a writable directory")
        dirs.append(d)
    return dirs[0], dirs[1]


def _serve_locked(
    cfg, socket_path: Path, state_dir: Path, log_dir: Path, err: TextIO, args: argparse.Namespace | None = None
) -> int:
    """The daemon (service/daemon.py) with this command line's log and live view."""
    from trms_rt.service.daemon import DaemonSetup, LiveHooks, run_daemon

    live = None
    if args is not None and getattr(args, "live", None) is not None:

        def live(recorder, hooks: LiveHooks):
            return live_view(
                args,
                recorder,
                err,
                status=hooks.status,
                submit=hooks.submit,
                cfg=cfg,
                settable=hooks.settable,
                apply=hooks.apply,
            )

    return run_daemon(
        DaemonSetup(
            cfg,
            socket_path,
            state_dir,
            log_dir,
            err,
            open_recorder=lambda path: start_recorder(cfg, path, realtime=True, command="serve"),
            live=live,
        )
    )


def cmd_ctl(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.config import load_config
    from trms_rt.service.control_socket import ctl_request, default_socket_path

    if args.action == "trials" and (args.n is None or args.n < 1):
        raise ConfigError("trms-rt ctl trials N: give N >= 1, e.g. `trms-rt ctl trials 10`")
    path = args.socket or default_socket_path(load_config(args.config).service.control_socket if args.config else "")
    req = {"cmd": args.action, **({"n": args.n} if args.action == "trials" else {})}
    reply = ctl_request(path, req)
    if args.json:
        out.write(json.dumps(reply) + "\n")
    elif not reply.get("ok"):
        err.write(f"trms-rt ctl: {reply.get('error')}\n")
    elif args.action == "status":
        st = reply["status"]
        lp = st.get("loop", {})
        out.write(f"{st.get('line', st.get('state'))}\n")
        if lp:
            out.write(
                f"loop {lp['rate_hz']:g} Hz: {lp['cycles']} cycles, {lp['overruns']} overruns, wake latency "
                f"p99 {lp['wake_latency_us']['p99']:.0f} µs, compute p99 {lp['compute_us']['p99']:.0f} µs\n"
            )
        for m in st.get("messages", []):
            out.write(f"  {m}\n")
    else:
        out.write(f"{args.action}: queued\n")
    return 0 if reply.get("ok") else 1


COMMANDS = {"run": cmd_run, "serve": cmd_serve, "ctl": cmd_ctl}
