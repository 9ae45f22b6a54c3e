"""``trms-rt`` command line: simulate, design, check-config.

Exit codes: 0 success, 1 the job ran but a figure failed (e.g. a trial
aborted), 2 bad input (config, arguments).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import os
import sys
from pathlib import Path
from typing import Sequence, TextIO

import numpy as np

from trms_rt import __version__
from trms_rt.config import config_errors, load_config
from trms_rt.errors import LogError, TrmsError

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config" / "trms.yaml"

EPILOG = """\
examples:
  trms-rt simulate -c config/trms.yaml --trials 10       the paper's experiment, offline
  trms-rt simulate -c config/trms.yaml --ilc p_type      the paper's P-type law (eq. 30)
  trms-rt simulate -c config/trms.yaml --json > t.jsonl  one JSON object per trial
  trms-rt design -c config/trms.yaml                     A, Â, B̂, ρ(Φ), ‖Φ‖₂ and checks
  trms-rt check-config config/trms.yaml                  every problem of a config at once
"""


def int_arg(lo: int, hi: int):
    """An argparse type: a whole number in lo..hi, else a message naming the range."""
    def parse(text: str) -> int:
        try:
            value = int(text) if len(text) < 20 else None
        except ValueError:
            value = None
        if value is None or not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text[:30]!r} is not a whole number from {lo} to {hi}")
        return value

    parse.__name__ = "whole number"
    return parse


def seconds_arg(text: str) -> float:
    """An argparse type: a finite duration > 0 s."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 and value < 1e7):
        raise argparse.ArgumentTypeError(f"{text[:30]!r} is not a duration in seconds (> 0)")
    return value


TRIALS = int_arg(1, 100_000)


def _config_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("-c", "--config", type=Path, default=DEFAULT_CONFIG,
                   help="YAML config (default: the shipped config/trms.yaml)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (also used to render ``--help``)."""
    parser = argparse.ArgumentParser(
        prog="trms-rt", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG,
        description="Model-free feedback linearisation (eq. 14, 24) and iterative learning control "
                    "(eq. 30) for the Twin Rotor MIMO System.")
    parser.add_argument("--version", action="version", version=f"trms-rt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser("simulate", help="run N trials offline on the plant model, faster than real time",
                         description="Run N trials of the configured scenario in-process (plant model with "
                                     "quantised encoders, rotor dynamics and voltage limits), learning "
                                     "between trials, and print a per-trial table.")
    _config_arg(sim)
    sim.add_argument("-n", "--trials", type=TRIALS, default=10, help="number of trials (default 10)")
    sim.add_argument("--ilc", choices=("p_type", "norm_optimal"), help="override ilc.law from the config")
    sim.add_argument("--seed", type=int_arg(0, 2**32 - 1), help="override plant.seed (sensor noise), 0..2^32-1")
    sim.add_argument("--json", action="store_true",
                     help="print one JSON object per trial on stdout (keys in README) instead of the table")
    sim.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    sim.add_argument("--log", type=Path, metavar="FILE.mcap", help="log every cycle, summaries and events to MCAP")
    sim.add_argument("--backend", choices=("sim", "can"), default="sim",
                     help="sim: plant in-process (default); can: the I/O node on bus.channel (e.g. an emulator)")
    sim.add_argument("--channel", help="with --backend can: override bus.channel")
    sim.add_argument("--interface", help="with --backend can: override bus.interface")
    sim.add_argument("--mode", choices=("lockstep", "realtime"), help="with --backend can: override emulator.mode")

    des = sub.add_parser("design", help="print the designed model and the ILC convergence checks",
                         description="Print A, Â, B̂, eig(A), ρ(Φ) of eq. 35 (Theorem 2) and the lifted 2-norm "
                                     "(monotonic convergence) for the configured law, and whether each holds.")
    _config_arg(des)
    des.add_argument("--json", action="store_true", help="machine-readable output")

    emu = sub.add_parser("emulate", help="run the emulated TRMS I/O node on the configured bus (hil/)",
                         description="Run the plant model as the CAN I/O node: answers SYNC with measurement "
                                     "frames, applies CMD, zeroes outputs on command timeout, injects faults. "
                                     "Events are printed as JSON lines.")
    _config_arg(emu)
    emu.add_argument("--mode", choices=("lockstep", "realtime"), help="override emulator.mode")
    emu.add_argument("--channel", help="override bus.channel (e.g. ws://127.0.0.1:PORT/ or vcan0)")
    emu.add_argument("--interface", help="override bus.interface (remote, socketcan, virtual)")
    emu.add_argument("--fault", action="append", default=[], metavar="KIND:FRAME:AT[:COUNT[:EVERY]]",
                     help="inject a fault, e.g. drop:angles:200:3 (repeatable); kinds: drop delay duplicate "
                          "reorder corrupt_crc stale_counter bad_value nan_value reboot silence deaf")
    emu.add_argument("--seconds", type=seconds_arg, help="stop after this many seconds (default: run until killed)")
    emu.add_argument("--timing", type=Path, metavar="FILE.npy",
                     help="at exit, write one row per SYNC: trial, cycle, received and answered (monotonic ns)")

    hub = sub.add_parser("hub", help="serve the loopback CAN hub on 127.0.0.1 (python-can-remote)",
                         description="A python-can bus shared by processes over 127.0.0.1 (for CI and "
                                     "machines without vcan). Binds loopback only.")
    hub.add_argument("--port", type=int_arg(1, 65535), default=54701, help="TCP port (default 54701)")

    hil = sub.add_parser("hil", help="emulator + controller as separate processes over the loopback bus",
                         description="Start the loopback hub and the emulated I/O node as separate processes, "
                                     "then run N trials over the bus (CAN backend) and print the per-trial table.")
    _config_arg(hil)
    hil.add_argument("-n", "--trials", type=TRIALS, default=10, help="number of trials (default 10)")
    hil.add_argument("--mode", choices=("lockstep", "realtime"), help="override emulator.mode")
    hil.add_argument("--ilc", choices=("p_type", "norm_optimal"), help="override ilc.law")
    hil.add_argument("--json", action="store_true", help="one JSON object per trial instead of the table")
    hil.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    hil.add_argument("--log", type=Path, metavar="FILE.mcap", help="log every cycle, summaries and events to MCAP")
    hil.add_argument("--fault", action="append", default=[], metavar="SPEC", help="passed to the emulator")

    nc = sub.add_parser(
        "node-check", help="conformance check of the I/O node on the bus (docs/protocol.md), one line per clause",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Drive the I/O node on the configured bus through a 3.8 s script — disarmed, armed at the test "
                    "voltage, broken commands (bad CRC, repeated counter, wrong data ID), commands stopped, "
                    "re-arm, e-stop — and judge every clause of docs/protocol.md with the measured figure. "
                    "Never commands more than node_check.test_voltage_V (≤ 1 V), forward only; leaves the node "
                    "disarmed. Nothing else may drive the node meanwhile.\n\n"
                    "exit status: 0 every clause passed, 1 some clause failed, 2 no node answered (or bad input)",
        epilog="examples:\n"
               "  trms-rt node-check -c config/trms.yaml --interface socketcan --channel can0\n"
               "  trms-rt node-check --wait-boot        then power the node up: judges its boot-up too")
    _config_arg(nc)
    nc.add_argument("--channel", help="override bus.channel (e.g. can0, vcan0, ws://127.0.0.1:PORT/)")
    nc.add_argument("--interface", help="override bus.interface (socketcan, remote, virtual)")
    nc.add_argument("--test-voltage", type=float, metavar="V",
                    help="override node_check.test_voltage_V (0.05..1 V)")
    nc.add_argument("--wait-boot", action="store_true",
                    help="wait for the node's boot-up heartbeat (power it up after starting) and judge it")
    nc.add_argument("--time-scale", type=float, default=1.0, metavar="X",
                    help="stretch the cycle and the answer budget X times (1..100; only for an emulated node in "
                         "lockstep mode on a slow, emulated machine)")
    nc.add_argument("--json", action="store_true", help="one JSON object per clause instead of the table")

    log = sub.add_parser("log", help="inspect or recover an MCAP log")
    logsub = log.add_subparsers(dest="log_command", required=True, metavar="ACTION")
    info = logsub.add_parser("info", help="channels, counts, trials, duration, problems",
                             description="What a log holds and what is wrong with it. Exit 0: complete and "
                                         "consistent; 1: problems found (listed); 2: not a readable MCAP file.")
    info.add_argument("file", type=Path)
    rec = logsub.add_parser("recover", help="rewrite a killed (unindexed) log into an indexed one",
                            description="Read a log front to back (as a killed writer left it) and write every "
                                        "whole record into a new, indexed file. The input is only read; OUT must "
                                        "not exist (it is written beside itself, then renamed into place). Exit 0: "
                                        "recovered; 1: nothing to recover; 2: unusable input or output.")
    rec.add_argument("src", type=Path, metavar="IN")
    rec.add_argument("dst", type=Path, metavar="OUT")

    rep = sub.add_parser("report", help="PNG figures (paper Figs. 4-11) and a Markdown summary from a log",
                         description="Figures of one trial (angles vs reference, errors, torques, control "
                                     "signals, disturbance estimates, input disturbances, rotor speeds and "
                                     "their derivatives), the convergence curve over trials, and summary.md.")
    rep.add_argument("file", type=Path, help="MCAP log from simulate/hil --log")
    rep.add_argument("-o", "--out", type=Path, default=Path("report"), help="output directory (default ./report)")
    rep.add_argument("--trial", type=int_arg(1, 10**9), help="trial to plot (default: the last one)")

    show = sub.add_parser("show-config", help="print the effective config as commented YAML",
                          description="Print the config (all defaults filled in) as YAML with every key's "
                                      "unit, allowed values and default; a template for a new config file.")
    show.add_argument("-c", "--config", type=Path, help="config to show (default: built-in defaults)")

    chk = sub.add_parser("check-config", help="validate a config file and list every problem",
                         description="Validate a config file; print every problem with its key, the value "
                                     "and what is allowed. Exit 0 when valid, 2 otherwise.")
    chk.add_argument("file", type=Path, help="YAML config to check")

    from trms_rt.cli_service import add_parsers

    add_parsers(sub, _config_arg)
    return parser


# ---------------------------------------------------------------------------- simulate

def _fmt_s(x: float | None) -> str:
    return "  -  " if x is None else f"{x:5.2f}"


def _step_label(s) -> str:
    return f"{s.axis[0]}@{s.t_s:g}s"


def _table_header(first) -> str:
    steps = "  ".join(f"{_step_label(s):>16}" for s in first.steps)
    return (f"{'trial':>5} {'RMS yaw':>8} {'RMS pit':>8} {'max yaw':>8} {'max pit':>8} "
            f"{'learn y':>8} {'learn p':>8}  {steps}  {'sat t/m %':>9}  update")


def _table_row(r) -> str:
    cells = []
    for s in r.steps:
        ratio = "" if s.ratio is None else f"/{s.ratio:4.2f}x"
        cells.append(f"{_fmt_s(s.settling_s)}{ratio:>7} {s.overshoot_pct:3.0f}%")
    sat = f"{100 * r.saturation_share[0]:3.0f}/{100 * r.saturation_share[1]:<3.0f}"
    upd = "accepted" if r.update.accepted else f"rejected ({r.update.reason})"
    if r.aborted:
        upd = f"ABORTED: {r.aborted}"
    return (f"{r.trial:5d} {r.rms_rad[0]:8.4f} {r.rms_rad[1]:8.4f} {r.max_abs_error_rad[0]:8.4f} "
            f"{r.max_abs_error_rad[1]:8.4f} {r.learning_rms_rad[0]:8.4f} {r.learning_rms_rad[1]:8.4f}  "
            + "  ".join(f"{c:>16}" for c in cells) + f"  {sat:>9}  {upd}")


def _progress(out: TextIO, k: int, n: int, r) -> None:
    width = 24
    done = int(width * k / n)
    out.write(f"\r[{'#' * done}{'.' * (width - done)}] trial {k}/{n}  RMS yaw {r.rms_rad[0]:.4f} "
              f"pitch {r.rms_rad[1]:.4f} rad  ({r.wall_s:.2f} s)")
    out.flush()


def cmd_simulate(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.trials import iterate_trials, with_overrides

    cfg = with_overrides(load_config(args.config), args.ilc)
    with _recorder(cfg, args.log, err, realtime=args.backend == "can" and cfg.emulator.mode == "realtime") as recorder:
        if args.backend == "sim":
            return _run_and_print(cfg, iterate_trials(cfg, args.trials, seed=args.seed, recorder=recorder),
                                  args, out, err)
        from trms_rt.backends import backend_class

        cfg = _bus_overrides(cfg, args)
        backend = backend_class(args.backend)(cfg)
        try:
            with _realtime_setup(cfg, backend, err):
                return _run_and_print(cfg, iterate_trials(cfg, args.trials, backend=backend, recorder=recorder,
                                                     loop=_loop_for(cfg, backend)),
                                      args, out, err,
                                      extra=f" over {cfg.bus.interface}:{cfg.bus.channel} ({cfg.emulator.mode})")
        finally:
            backend.close()


@contextlib.contextmanager
def _realtime_setup(cfg, backend, err: TextIO):
    """The loop's real-time setup (SCHED_FIFO, locked memory, ...) around a real-time run, as for ``run``.

    Entered after the log writer thread started (it must not inherit SCHED_FIFO); refused
    steps are printed, the rest is silent.
    """
    if not backend.realtime:
        yield
        return
    from trms_rt.rtsetup import prepare_realtime

    rt = prepare_realtime(cfg.loop)
    for line in rt.lines():
        if line.startswith("WARN"):
            err.write(f"trms-rt: real-time setup: {line}\n")
    try:
        yield
    finally:
        rt.release()


def _loop_for(cfg, backend):
    """A wall-clock FixedRateLoop for a real-time backend, None for lockstep/offline ones."""
    if not backend.realtime:
        return None
    from trms_rt.session import make_loop

    return make_loop(cfg)


def start_recorder(cfg, path: Path, realtime: bool, **metadata: str):
    """A started Recorder on ``path`` with the config and the DBC attached and the log.* settings.

    ``realtime``: drop (and count) records when the queue is full instead of waiting for room.
    """
    from trms_rt.errors import LogError
    from trms_rt.recorder import Recorder

    p = Path(path)
    if p.is_dir() or not p.parent.is_dir():
        raise LogError(f"--log {p}: {'is a directory' if p.is_dir() else f'directory {p.parent} does not exist'}; "
                       "give a file path in an existing directory")
    if p.is_file() and p.stat().st_size > 0:  # never over an earlier log (a device such as /dev/full is fine)
        raise LogError(f"--log {p}: exists; give a new file name (logs are never overwritten)")
    attachments = {}
    if Path(cfg.source).is_file():
        attachments["config.yaml"] = ("application/yaml", Path(cfg.source).read_bytes())
    if Path(cfg.bus.dbc_file).is_file():
        attachments["trms.dbc"] = ("text/plain", Path(cfg.bus.dbc_file).read_bytes())
    return Recorder(path, metadata={"config": str(cfg.source), **metadata}, attachments=attachments,
                    policy=cfg.log.on_error, queue_size=cfg.log.queue_size, flush_period_s=cfg.log.flush_period_s,
                    wait_when_full=not realtime).start()


@contextlib.contextmanager
def _recorder(cfg, path: Path | None, err: TextIO, realtime: bool = False):
    """A started Recorder for ``--log FILE`` (config and DBC attached), or None."""
    if path is None:
        yield None
        return
    rec = start_recorder(cfg, path, realtime)
    try:
        yield rec
    finally:
        stats = rec.close()
        err.write(f"log {path}: {stats['written']} records written, {stats['dropped']} dropped"
                  + (f", ERROR: {stats['error']}" if stats["error"] else "") + "\n")


def _ratio(x: float) -> str:
    """A speed against real time that stays readable below 1× (0.04×, not 0×)."""
    return f"{x:.0f}x" if x >= 10 else f"{x:.2g}x"


def _run_and_print(cfg, trials_iter, args: argparse.Namespace, out: TextIO, err: TextIO, extra: str = "") -> int:
    show = not args.no_progress and err.isatty()
    results = []
    for r in trials_iter:
        results.append(r)
        if show:
            _progress(err, r.trial, args.trials, r)
        if args.json:
            out.write(json.dumps(r.as_dict()) + "\n")
            out.flush()
    if show:
        err.write("\n")
    if not args.json:
        out.write(f"trms-rt {__version__}  config {cfg.source}  law {cfg.ilc.law}  "
                  f"{args.trials} trial(s) of {cfg.trial.duration_s:g} s\n")
        out.write("errors in rad against the raw reference; steps: settling s / ratio to the "
                  "minimum-time bound, overshoot %\n")
        out.write(_table_header(results[0]) + "\n")
        for r in results:
            out.write(_table_row(r) + "\n")
        wall = sum(r.wall_s for r in results)
        out.write(f"{len(results)} trial(s) in {wall:.2f} s wall = "
                  f"{_ratio(len(results) * cfg.trial.duration_s / wall)} real time{extra}\n")
    return 1 if any(r.aborted for r in results) else 0


# ---------------------------------------------------------------------------- fieldbus

def _bus_overrides(cfg, args):
    bus = cfg.bus
    if getattr(args, "channel", None):
        bus = dataclasses.replace(bus, channel=args.channel)
    if getattr(args, "interface", None):
        bus = dataclasses.replace(bus, interface=args.interface)
    emu = cfg.emulator
    if getattr(args, "mode", None):
        emu = dataclasses.replace(emu, mode=args.mode)
    if getattr(args, "fault", None):
        from hil.faults import parse_fault

        emu = dataclasses.replace(emu, faults=emu.faults + tuple(parse_fault(f) for f in args.fault))
    return dataclasses.replace(cfg, bus=bus, emulator=emu)


def cmd_emulate(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    import signal

    from hil.emulator import IoNode
    from trms_rt.backends.can_bus import open_bus
    from trms_rt.protocol.codec import Protocol

    cfg = _bus_overrides(load_config(args.config), args)
    proto = Protocol.for_config(cfg)
    if args.timing is not None and (args.timing.exists() or not args.timing.parent.is_dir()):
        raise LogError(f"--timing {args.timing}: {'exists' if args.timing.exists() else 'no such directory'}; "
                       "give a new file in an existing directory")
    bus = open_bus(cfg)
    node = IoNode(cfg, bus, proto, events=out)
    if cfg.emulator.mode == "realtime" and cfg.emulator.sched_priority:
        import gc

        from trms_rt.rtsetup import prepare_realtime

        rep = prepare_realtime(dataclasses.replace(cfg.loop, sched_priority=cfg.emulator.sched_priority))
        for line in rep.lines():
            if line.startswith("WARN"):
                err.write(f"emulate: {line}\n")
        gc.disable()  # collected between trials (EMU_RESET) and while no SYNC comes
        node.hold_collections = True

    def stop(*_):
        node.running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        node.run(args.seconds)
    finally:
        bus.shutdown()
        if args.timing is not None:
            np.save(args.timing, node.timing_rows_in_order())
    return 0


def cmd_hub(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from hil.hub import main as hub_main

    return hub_main(["--port", str(args.port)])


def cmd_hil(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from hil.processes import hil_session
    from trms_rt.backends.can_bus import CanBackend
    from trms_rt.trials import iterate_trials, with_overrides

    cfg = with_overrides(_bus_overrides(load_config(args.config), args), args.ilc)
    with hil_session(cfg, args.config, faults=args.fault, log=err) as live_cfg, \
            _recorder(live_cfg, args.log, err, realtime=live_cfg.emulator.mode == "realtime") as recorder:
        backend = CanBackend(live_cfg)
        try:
            with _realtime_setup(live_cfg, backend, err):
                code = _run_and_print(live_cfg, iterate_trials(live_cfg, args.trials, backend=backend, recorder=recorder,
                                                     loop=_loop_for(live_cfg, backend)),
                                      args, out, err,
                                      extra=f" over {live_cfg.bus.interface}:{live_cfg.bus.channel} "
                                            f"({live_cfg.emulator.mode})")
                rt = np.asarray(backend.round_trip_s) * 1e3
                if len(rt) and not args.json:
                    bad = {k: v for k, v in backend.stats.items() if not k.endswith((":ok", ":initial"))}
                    out.write(f"SYNC→measurement round trip: p50 {np.percentile(rt, 50):.3f} ms, "
                              f"p99 {np.percentile(rt, 99):.3f} ms over {len(rt)} cycles; "
                              f"frame problems: {bad or 'none'}\n")
        finally:
            backend.close()
    return code


def cmd_node_check(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.backends.can_bus import open_bus
    from trms_rt.conformance import CLAUSES, judge
    from trms_rt.nodecheck import NoNode, NodeChecker
    from trms_rt.protocol.codec import Protocol

    cfg = _bus_overrides(load_config(args.config), args)
    volts = cfg.node_check.test_voltage_V if args.test_voltage is None else args.test_voltage
    if not 0.05 <= volts <= min(1.0, cfg.control.actuator.voltage_limit_V):
        err.write(f"trms-rt node-check: --test-voltage {volts!r} V is outside 0.05..1 V (and the config's "
                  f"voltage_limit_V {cfg.control.actuator.voltage_limit_V:g} V); the check drives the rotors at it\n")
        return 2
    if not 1.0 <= args.time_scale <= 100.0:
        err.write(f"trms-rt node-check: --time-scale {args.time_scale!r} is outside 1..100\n")
        return 2
    proto = Protocol.for_config(cfg)
    bus = open_bus(cfg)
    try:
        checker = NodeChecker(cfg, bus, proto, volts, args.time_scale, args.wait_boot,
                              progress=lambda m: err.write(f"node-check: {m}\n"))
        try:
            trace = checker.run()
        except NoNode as exc:
            err.write(f"trms-rt node-check: {exc}\n")
            return 2
    finally:
        bus.shutdown()
    results = judge(trace)
    if args.json:
        for r in results:
            out.write(json.dumps({"clause": r.clause, "verdict": r.verdict.value, "figure": r.figure,
                                  "rule": CLAUSES[r.clause]}) + "\n")
    else:
        out.write(f"node-check of {cfg.bus.interface}:{cfg.bus.channel} against docs/protocol.md "
                  f"(DBC {proto.source}), {len(trace.cycles)} cycles, test voltage {volts:g} V\n")
        width = max(len(c) for c in CLAUSES)
        for r in results:
            out.write(f"{r.verdict.value:4}  {r.clause:{width}}  {r.figure}\n")
        failed = [r.clause for r in results if not r.passed]
        out.write(f"{len(results) - len(failed)}/{len(results)} clauses pass"
                  + (f"; failed: {', '.join(failed)}" if failed else "") + "\n")
        if trace.other_traffic:
            out.write(f"other traffic heard (ignored): {trace.other_traffic}\n")
    return 0 if all(r.passed for r in results) else 1


# ---------------------------------------------------------------------------- design

def design_report(cfg) -> dict:
    """Everything ``trms-rt design`` prints, as plain data."""
    from trms_rt.design import linear_model, p_type_phi, spectral_radius, two_norm, lower_triangular_radius
    from trms_rt.ilc import design_ilc, error_map, learning_map

    model = linear_model(cfg.control.gamma1, cfg.control.gamma2, cfg.ilc.period_s)
    n = round(cfg.trial.duration_s / cfg.ilc.period_s)
    d = design_ilc(cfg.ilc, model, n)
    eig = np.linalg.eigvals(model.A)
    axes = {}
    for a, name in enumerate(("yaw", "pitch")):
        cb = float((model.C @ model.B_hat)[a, a])
        k = cfg.ilc.learning_gain[a]
        phi_p = p_type_phi(d.lifted[a], k)
        lm = learning_map(d, a)
        em = error_map(d, a)
        axes[name] = {
            "CB_hat": cb,
            "p_type_gain": k,
            "p_type_rho_phi": abs(1.0 - cb * k),  # eq. 35 is lower-triangular: ρ = |1 − C B̂ K|
            "p_type_rho_phi_numeric": lower_triangular_radius(phi_p),
            "p_type_phi_2norm": two_norm(phi_p),
            "law_error_map_rho": spectral_radius(em),
            "law_error_map_2norm": two_norm(em),
            "law_learning_map_rho": spectral_radius(lm),
            "law_learning_map_2norm": two_norm(lm),
        }
    return {
        "law": cfg.ilc.law, "period_s": cfg.ilc.period_s, "samples_per_trial": n,
        "A": model.A.tolist(), "A_hat": model.A_hat.tolist(), "B_hat": model.B_hat.tolist(),
        "eig_A": [[float(e.real), float(e.imag)] for e in eig],
        "A_hurwitz": bool(np.max(eig.real) < 0),
        "axes": axes,
        "theorem2_p_type_schur": all(v["p_type_rho_phi"] < 1 for v in axes.values()),
        "p_type_monotonic": all(v["p_type_phi_2norm"] < 1 for v in axes.values()),
        "law_converges": all(v["law_learning_map_rho"] < 1 for v in axes.values()),
        "law_monotonic": all(v["law_learning_map_2norm"] <= 1 + 1e-9 for v in axes.values()),
    }


def _matrix(out: TextIO, name: str, m: list) -> None:
    out.write(f"{name} =\n")
    for row in m:
        out.write("  [" + " ".join(f"{v:11.4g}" for v in row) + "]\n")


def cmd_design(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    cfg = load_config(args.config)
    rep = design_report(cfg)
    if args.json:
        out.write(json.dumps(rep, indent=2) + "\n")
        return 0
    ok = {True: "holds", False: "DOES NOT HOLD"}
    out.write(f"designed model (eq. 16), Γ1 = diag{cfg.control.gamma1}, Γ2 = diag{cfg.control.gamma2}; "
              f"outer loop T = {rep['period_s']:g} s, N = {rep['samples_per_trial']}\n")
    _matrix(out, "A", rep["A"])
    _matrix(out, "Â = e^{A T}", rep["A_hat"])
    _matrix(out, "B̂ = ∫ e^{A s} B ds", rep["B_hat"])
    out.write("eig(A) = " + ", ".join(f"{r:.3g}{i:+.3g}j" for r, i in rep["eig_A"])
              + f"   A Hurwitz: {ok[rep['A_hurwitz']]}\n\n")
    for name, v in rep["axes"].items():
        out.write(f"{name:5s}: C B̂ = {v['CB_hat']:.4g}; P-type K = {v['p_type_gain']:g}: "
                  f"ρ(Φ) = |1 − C B̂ K| = {v['p_type_rho_phi']:.4f}, ‖Φ‖₂ = {v['p_type_phi_2norm']:.4g}\n")
        out.write(f"       {rep['law']}: learning map ρ = {v['law_learning_map_rho']:.4f}, "
                  f"‖·‖₂ = {v['law_learning_map_2norm']:.4f}; error map ρ = {v['law_error_map_rho']:.4f}, "
                  f"‖·‖₂ = {v['law_error_map_2norm']:.4f}\n")
    out.write(f"\nTheorem 2 (P-type Φ Schur): {ok[rep['theorem2_p_type_schur']]}\n")
    out.write(f"P-type monotonic (‖Φ‖₂ < 1): {ok[rep['p_type_monotonic']]}\n")
    out.write(f"{rep['law']} converges on the designed model (ρ < 1): {ok[rep['law_converges']]}\n")
    out.write(f"{rep['law']} monotonic on the designed model (‖·‖₂ ≤ 1): {ok[rep['law_monotonic']]}\n")
    return 0


# ---------------------------------------------------------------------------- check-config

def cmd_check_config(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.errors import DbcError
    from trms_rt.protocol.codec import Protocol

    problems = config_errors(args.file)
    if not problems:  # the DBC and a CSV reference are part of the config: checked against what it needs
        from trms_rt.trials import make_scenario

        try:
            cfg = load_config(args.file)
            Protocol.for_config(cfg)
            make_scenario(cfg)
        except DbcError as exc:
            problems = exc.problems
        except TrmsError as exc:
            problems = [str(exc)]
    if not problems:
        out.write(f"{args.file}: OK\n")
        return 0
    err.write(f"{args.file}: {len(problems)} problem(s)\n")
    for p in problems:
        err.write(f"  {p}\n")
    return 2


def cmd_log(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.logtools import log_info_text
    from trms_rt.recorder import recover

    if args.log_command == "info":
        text, ok = log_info_text(args.file)
        out.write(text)
        return 0 if ok else 1
    rep = recover(args.src, args.dst)
    n = sum(rep["messages"].values())
    if not n:
        err.write(f"trms-rt log recover: no whole message in {args.src}; {args.dst} not written\n")
        return 1
    out.write(f"recovered {n} messages into {args.dst} (indexed): "
              + (", ".join(f"{t} {k}" for t, k in sorted(rep["messages"].items())) or "none")
              + f"; truncated tail dropped: {'yes' if rep['truncated_tail'] else 'no'}\n")
    return 0 if n else 1


def cmd_report(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.report import write_report

    files, _ = write_report(args.file, args.out, args.trial)
    for f in files:
        out.write(f"{f}\n")
    return 0


def cmd_show_config(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.config import Config, render_yaml

    cfg = load_config(args.config) if args.config else Config()
    out.write(render_yaml(cfg, header=CONFIG_HEADER))
    return 0


CONFIG_HEADER = """\
# trms-rt configuration. Units are in the key names or in the comment after each value;
# each comment also gives the allowed range and the built-in default.
# Axis order is always [yaw, pitch]; rotor order [tail, main] (tail drives yaw).
# Validate with: trms-rt check-config FILE   Regenerate a template: trms-rt show-config"""

COMMANDS = {"simulate": cmd_simulate, "design": cmd_design, "check-config": cmd_check_config,
            "show-config": cmd_show_config, "emulate": cmd_emulate, "hub": cmd_hub, "hil": cmd_hil,
            "log": cmd_log, "report": cmd_report, "node-check": cmd_node_check}


def _command(name: str):
    if name in COMMANDS:
        return COMMANDS[name]
    from trms_rt.cli_service import COMMANDS as SERVICE_COMMANDS

    return SERVICE_COMMANDS[name]


def main(argv: Sequence[str] | None = None, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Entry point of the ``trms-rt`` console script; returns the exit code."""
    out = out or sys.stdout
    err = err or sys.stderr
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):  # usage and --help go where told
            args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a bad argument (2, message printed)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return _command(args.command)(args, out, err)
    except TrmsError as exc:
        err.write(f"trms-rt {args.command}: {exc}\n")
        return 2
    except OSError as exc:  # a file or device the user named (permissions, full disk, not a directory)
        where = f"{exc.filename}: " if exc.filename else ""
        err.write(f"trms-rt {args.command}: {where}{exc.strerror or exc}\n")
        return 2
    except KeyboardInterrupt:
        err.write(f"\ntrms-rt {args.command}: interrupted\n")
        return 130
    except Exception as exc:  # a bug met by some input: one line for the user, the traceback for a report
        logging.getLogger("trms_rt").debug("unexpected error", exc_info=True)
        err.write(f"trms-rt {args.command}: unexpected error {type(exc).__name__}: {str(exc)[:200]}; "
                  "this is a bug: rerun with TRMS_RT_DEBUG=1 for the traceback and report it\n")
        if os.environ.get("TRMS_RT_DEBUG"):
            import traceback

            traceback.print_exc(file=err)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
