"""``emulate``, ``hub``, ``hil``, ``node-check``: the commands on a CAN bus."""

from __future__ import annotations

import argparse
import dataclasses
import json
from typing import TextIO

import numpy as np

from trms_rt.cli.common import (
    TRIALS,
    add_live_args,
    bus_overrides,
    check_new_file,
    config_arg,
    int_arg,
    live_view,
    loop_for,
    optional_recorder,
    path_arg,
    realtime_setup,
    run_and_print,
    seconds_arg,
    text_arg,
    with_log_status,
)
from trms_rt.config import load_config


def add_parsers(sub) -> None:
    """Add this module's commands to the ``trms-rt`` sub-command parser."""
    _add_emulate(sub)
    _add_hub(sub)
    _add_hil(sub)
    _add_node_check(sub)


def _add_emulate(sub) -> None:
    """Add emulate: the plant emulator as a CAN node."""
    emu = sub.add_parser(
        "emulate",
        help="run the emulated TRMS I/O node on the configured bus",
        description="Run the plant model as the CAN I/O node: answers SYNC with measurement "
        "frames, applies CMD, zeroes outputs on command timeout, injects faults. "
        "Events are printed as JSON lines.",
    )
    config_arg(emu)
    emu.add_argument("--mode", choices=("lockstep", "realtime"), help="override emulator.mode")
    emu.add_argument("--channel", type=text_arg, help="override bus.channel (e.g. ws://127.0.0.1:PORT/ or vcan0)")
    emu.add_argument("--interface", type=text_arg, help="override bus.interface (remote, socketcan, virtual)")
    emu.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND:FRAME:AT[:COUNT[:EVERY]]",
        help="inject a fault, e.g. drop:angles:200:3 (repeatable); kinds: drop delay duplicate "
        "reorder corrupt_crc stale_counter bad_value nan_value reboot silence deaf",
    )
    emu.add_argument("--seconds", type=seconds_arg, help="stop after this many seconds (default: run until killed)")
    emu.add_argument(
        "--timing",
        type=path_arg,
        metavar="FILE.npy",
        help="at exit, write one row per SYNC: trial, cycle, received and answered (monotonic ns)",
    )


def _add_hub(sub) -> None:
    """Add hub: the TCP CAN hub."""
    hub = sub.add_parser(
        "hub",
        help="serve the loopback CAN hub on 127.0.0.1 (python-can-remote)",
        description="A python-can bus shared by processes over 127.0.0.1 (for CI and "
        "machines without vcan). Binds loopback only.",
    )
    config_arg(hub)
    hub.add_argument(
        "--port", type=int_arg(1, 65535), help="TCP port (default: emulator.hub_port of the config, 54701)"
    )
    hub.add_argument(
        "--sched-priority",
        type=int_arg(0, 99),
        default=0,
        metavar="0..99",
        help="SCHED_FIFO priority of the hub's threads (0 = leave SCHED_OTHER; real-time HIL)",
    )
    hub.add_argument(
        "--timing",
        type=path_arg,
        metavar="FILE.npy",
        help="at exit, write one row per forwarded frame: frame id, payload, received, "
        "write start, write end (monotonic ns)",
    )


def _add_hil(sub) -> None:
    """Add hil: trials against a launched emulator."""
    hil = sub.add_parser(
        "hil",
        help="emulator + controller as separate processes over the loopback bus",
        description="Start the loopback hub and the emulated I/O node as separate processes, "
        "then run N trials over the bus (CAN backend) and print the per-trial table.",
    )
    config_arg(hil)
    hil.add_argument("-n", "--trials", type=TRIALS, default=10, help="number of trials (default 10)")
    hil.add_argument("--mode", choices=("lockstep", "realtime"), help="override emulator.mode")
    hil.add_argument("--ilc", choices=("p_type", "norm_optimal"), help="override ilc.law")
    hil.add_argument("--json", action="store_true", help="one JSON object per trial instead of the table")
    hil.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    hil.add_argument("--log", type=path_arg, metavar="FILE.mcap", help="log every cycle, summaries and events to MCAP")
    hil.add_argument("--fault", action="append", default=[], metavar="SPEC", help="passed to the emulator")
    add_live_args(hil)


def _add_node_check(sub) -> None:
    """Add node-check: a node judged against docs/protocol.md."""
    nc = sub.add_parser(
        "node-check",
        help="conformance check of the I/O node on the bus (docs/protocol.md), one line per clause",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Drive the I/O node on the configured bus through a 4 s script — armed at 0 V before any "
        "disarm (the boot latch), disarmed, armed at the test voltage, broken commands (bad CRC, repeated "
        "counter, wrong data ID, counter jump), commands stopped, re-arm, e-stop — and judge every clause "
        "of docs/protocol.md (the protocol version its DBC names) with the measured figure. "
        "Never commands more than node_check.test_voltage_V (≤ 1 V), forward only; leaves the node "
        "disarmed. Nothing else may drive the node meanwhile. The check takes the controller's real-time "
        "setup (loop.sched_priority SCHED_FIFO, locked memory; a refused step is a warning): the "
        "answer times are measured on this PC's clock (not with --time-scale > 1).\n\n"
        "exit status: 0 every clause passed, 1 some clause failed, 2 no node answered (or bad input)",
        epilog="examples:\n"
        "  trms-rt node-check -c config/trms.yaml --interface socketcan --channel can0\n"
        "  trms-rt node-check --wait-boot        then power the node up: judges its boot-up too",
    )
    config_arg(nc)
    nc.add_argument("--channel", type=text_arg, help="override bus.channel (e.g. can0, vcan0, ws://127.0.0.1:PORT/)")
    nc.add_argument("--interface", type=text_arg, help="override bus.interface (socketcan, remote, virtual)")
    nc.add_argument("--test-voltage", type=float, metavar="V", help="override node_check.test_voltage_V (0.05..1 V)")
    nc.add_argument(
        "--wait-boot",
        action="store_true",
        help="wait for the node's boot-up heartbeat (power it up after starting) and judge it",
    )
    nc.add_argument(
        "--time-scale",
        type=float,
        default=1.0,
        metavar="X",
        help="stretch the cycle and the answer budget X times (1..100; only for an emulated node in "
        "lockstep mode on a slow, emulated machine)",
    )
    nc.add_argument("--json", action="store_true", help="one JSON object per clause instead of the table")


def cmd_emulate(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    import signal

    from trms_rt.backends.can_bus import open_bus
    from trms_rt.emulator.node import IoNode
    from trms_rt.protocol.codec import Protocol

    cfg = bus_overrides(load_config(args.config), args)
    proto = Protocol.for_config(cfg)
    if args.timing is not None:
        check_new_file("--timing", args.timing)
    bus = open_bus(cfg)
    node = IoNode(cfg, bus, proto, events=out)
    if cfg.emulator.mode == "realtime" and cfg.emulator.sched_priority:
        import gc

        from trms_rt.runtime.rtsetup import prepare_realtime

        rep = prepare_realtime(  # the controller's CPU (loop.cpu) is not the node's
            dataclasses.replace(cfg.loop, sched_priority=cfg.emulator.sched_priority, cpu=-1)
        )
        for line in rep.lines():
            if line.startswith("WARN"):
                err.write(f"emulate: {line}\n")
        gc.disable()  # collected between trials (EMU_RESET) and while no SYNC comes
        node.hold_collections = True

    def stop(*_):
        node.running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    status = 0
    try:
        node.run(args.seconds)
    finally:
        bus.shutdown()
        if args.timing is not None:
            from trms_rt.newfile import save_timing

            status = save_timing("trms-rt emulate", args.timing, node.timing_rows_in_order())
    return status


def cmd_hub(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.emulator.hub import serve

    port = args.port if args.port is not None else load_config(args.config).emulator.hub_port
    if args.timing is not None:
        check_new_file("--timing", args.timing)
    return serve(port, args.sched_priority, args.timing)


def cmd_hil(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.backends.emulated import can_node_backend
    from trms_rt.emulator.launcher import hil_session
    from trms_rt.planning.planner import planner_for
    from trms_rt.runtime.trials import TrialRun, iterate_trials, with_overrides

    cfg = with_overrides(bus_overrides(load_config(args.config), args), args.ilc)
    with (
        hil_session(cfg, args.config, faults=args.fault, log=err) as live_cfg,
        optional_recorder(live_cfg, args.log, err, realtime=live_cfg.emulator.mode == "realtime") as logger,
        live_view(args, logger, err, cfg=live_cfg) as recorder,
    ):
        backend = can_node_backend(live_cfg)
        try:
            with realtime_setup(live_cfg, backend.realtime), planner_for(live_cfg) as planner:
                code = run_and_print(
                    live_cfg,
                    iterate_trials(
                        live_cfg,
                        args.trials,
                        TrialRun(backend=backend, recorder=recorder, loop=loop_for(live_cfg, backend), planner=planner),
                    ),
                    args,
                    out,
                    err,
                    extra=f" over {live_cfg.bus.interface}:{live_cfg.bus.channel} ({live_cfg.emulator.mode})",
                )
                rt = np.asarray(backend.round_trip_s) * 1e3
                if len(rt) and not args.json:
                    bad = backend.problems()
                    out.write(
                        f"SYNC→measurement round trip: p50 {np.percentile(rt, 50):.3f} ms, "
                        f"p99 {np.percentile(rt, 99):.3f} ms over {len(rt)} cycles; "
                        f"frame problems: {bad or 'none'}\n"
                    )
        finally:
            backend.close()
    return with_log_status(code, logger)


def cmd_node_check(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.backends.can_bus import open_bus
    from trms_rt.backends.nodecheck import NodeChecker, NoNode
    from trms_rt.protocol.codec import Protocol
    from trms_rt.protocol.conformance import CLAUSES, judge

    cfg = bus_overrides(load_config(args.config), args)
    volts = cfg.node_check.test_voltage_V if args.test_voltage is None else args.test_voltage
    if not 0.05 <= volts <= min(1.0, cfg.control.actuator.voltage_limit_V):
        err.write(
            f"trms-rt node-check: --test-voltage {volts!r} V is outside 0.05..1 V (and the config's "
            f"voltage_limit_V {cfg.control.actuator.voltage_limit_V:g} V); the check drives the rotors at it\n"
        )
        return 2
    if not 1.0 <= args.time_scale <= 100.0:
        err.write(f"trms-rt node-check: --time-scale {args.time_scale!r} is outside 1..100\n")
        return 2
    proto = Protocol.for_config(cfg)
    bus = open_bus(cfg)
    try:
        checker = NodeChecker(
            cfg,
            bus,
            proto,
            volts,
            args.time_scale,
            args.wait_boot,
            progress=lambda m: print(f"node-check: {m}", file=err),
        )
        # the answer times are taken on this process's clock: scheduled as the controller's loop is,
        # so that a busy PC's delays of the check are not blamed on the node; a stretched cycle is an
        # emulated machine's, against a lockstep node, and stays as it was
        with realtime_setup(cfg, args.time_scale == 1.0):
            trace = checker.run()
    except NoNode as exc:
        err.write(f"trms-rt node-check: {exc}\n")
        return 2
    finally:
        bus.shutdown()
    results = judge(trace)
    if args.json:
        for r in results:
            out.write(
                json.dumps(
                    {"clause": r.clause, "verdict": r.verdict.value, "figure": r.figure, "rule": CLAUSES[r.clause]}
                )
                + "\n"
            )
    else:
        out.write(
            f"node-check of {cfg.bus.interface}:{cfg.bus.channel} against docs/protocol.md "
            f"(DBC {proto.source}), {len(trace.cycles)} cycles, test voltage {volts:g} V\n"
        )
        width = max(len(c) for c in CLAUSES)
        for r in results:
            out.write(f"{r.verdict.value:4}  {r.clause:{width}}  {r.figure}\n")
        failed = [r.clause for r in results if not r.passed]
        out.write(
            f"{len(results) - len(failed)}/{len(results)} clauses pass"
            + (f"; failed: {', '.join(failed)}" if failed else "")
            + "\n"
        )
        if trace.other_traffic:
            out.write(f"other traffic heard (ignored): {trace.other_traffic}\n")
    return 0 if all(r.passed for r in results) else 1


COMMANDS = {"emulate": cmd_emulate, "hub": cmd_hub, "hil": cmd_hil, "node-check": cmd_node_check}
