"""``log info``, ``log recover``, ``report``, ``identify``: reading what a run left."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TextIO

from trms_rt.cli.common import (
    add_live_origin_arg,
    check_new_file,
    config_arg,
    config_flags,
    int_arg,
    path_arg,
    write_new_file,
)
from trms_rt.config import load_config


def add_parsers(sub) -> None:
    """Add this module's commands to the ``trms-rt`` sub-command parser."""
    rpl = sub.add_parser(
        "replay",
        help="play a log to the Foxglove live view at 1x or N x speed",
        description="Serve the live view (as --live does) and publish the log's messages on their "
        "topics, paced by their log times divided by --speed. Ctrl-C stops.",
    )
    rpl.add_argument("file", type=path_arg, metavar="LOG.mcap")
    rpl.add_argument(
        "--live",
        default="127.0.0.1:8765",
        metavar="[HOST:]PORT",
        help="where the live view listens (default 127.0.0.1:8765)",
    )
    rpl.add_argument("--live-public", action="store_true", help="allow a non-loopback --live address")
    add_live_origin_arg(rpl)
    rpl.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1 = real time; 0.1..1000)")
    rpl.add_argument(
        "--wait", type=float, default=0.0, metavar="S", help="seconds to wait for a client before playing (default 0)"
    )
    idf = sub.add_parser(
        "identify",
        help="fit the rig's inertia, thrust, rotor inertia and delay from logged runs",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Fit, from the cycles of one or more MCAP logs (simulate/hil/run/serve --log; trials from "
        "rest are enough), the beam inertia and thrust scales, the rotors' inertia scale and the "
        "command → measurement delay, with 95 % intervals, by equation error against the nominal "
        "plant of the config. Writes the config overlay to OUT (never over an existing file) and "
        "prints the fit and the replay RMS of angles and rotor speeds (1 s windows) before and "
        "after.\n\nexit status: 0 fitted, 1 too little data, 2 unreadable input",
        epilog="example:\n  trms-rt identify run1.mcap run2.mcap -c config/trms.yaml -o rig.yaml\n"
        "  then apply it as an overlay: trms-rt simulate -c config/trms.yaml -c rig.yaml",
    )
    config_arg(idf)
    idf.add_argument("logs", nargs="+", type=path_arg, metavar="LOG.mcap")
    idf.add_argument(
        "-o", "--out", type=path_arg, required=True, metavar="rig.yaml", help="the fitted overlay (new file)"
    )
    log = sub.add_parser("log", help="inspect or recover an MCAP log")
    logsub = log.add_subparsers(dest="log_command", required=True, metavar="ACTION")
    info = logsub.add_parser(
        "info",
        help="channels, counts, trials, duration, problems",
        description="What a log holds and what is wrong with it. Exit 0: complete and "
        "consistent; 1: problems found (listed); 2: not a readable MCAP file.",
    )
    info.add_argument("file", type=path_arg)
    rec = logsub.add_parser(
        "recover",
        help="rewrite a killed (unindexed) log into an indexed one",
        description="Read a log front to back (as a killed writer left it) and write every "
        "whole record into a new, indexed file. The input is only read; OUT must "
        "not exist and is never replaced (it is written beside itself, then linked into place). Exit 0: "
        "recovered; 1: nothing to recover; 2: unusable input or output.",
    )
    rec.add_argument("src", type=path_arg, metavar="IN")
    rec.add_argument("dst", type=path_arg, metavar="OUT")
    exp = logsub.add_parser(
        "export",
        help="every cycle as named arrays with units: .mat (MATLAB), .csv, .parquet (pandas)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Write every cycle's signals (time, references, angles, rates, estimates, feedforward, "
        "torques, commands, rotor speeds, flags) of the log's trials, or of --trial K (repeat for more), into a "
        "new file by its suffix: .mat (scipy; MATLAB: S = load('OUT.mat'); S.trial_3.yaw_rad; one struct per "
        "trial with its summary, and units and config_yaml), .csv (a header line of names with units; beside it "
        "OUT-summaries.jsonl and OUT-config.yaml) or .parquet (pyarrow, the export extra; units as field "
        "metadata, summaries and config as file metadata; pandas.read_parquet reads it). A damaged or killed log "
        "exports what it can read and says what it skipped.\n\nexit status: 0 exported, 1 exported with parts "
        "of the log skipped (listed) or no cycle found, 2 unreadable input or bad output name",
        epilog="examples:\n  trms-rt log export run.mcap -o run.mat\n  trms-rt log export run.mcap --trial 10 -o "
        "t10.csv\n  python -c \"import trms_rt; print(trms_rt.log_frames('run.mcap')[10].describe())\"",
    )
    exp.add_argument("file", type=path_arg, metavar="LOG.mcap")
    exp.add_argument("--trial", type=int_arg(1, 10**9), action="append", help="only this trial (repeat for more)")
    exp.add_argument("-o", "--out", type=path_arg, required=True, metavar="OUT.mat|OUT.csv|OUT.parquet")

    rep = sub.add_parser(
        "report",
        help="PNG figures (paper Figs. 4-11) and a Markdown summary from a log",
        description="Figures of one trial (angles vs reference, errors, torques, control "
        "signals, disturbance estimates, input disturbances, rotor speeds and "
        "their derivatives), the convergence curve over trials, and summary.md.",
    )
    rep.add_argument("file", type=path_arg, help="MCAP log from simulate/hil --log")
    rep.add_argument("-o", "--out", type=path_arg, default=Path("report"), help="output directory (default ./report)")
    rep.add_argument("--trial", type=int_arg(1, 10**9), help="trial to plot (default: the last one)")


def cmd_log(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.logs.logread import recover
    from trms_rt.offline.logtools import log_info_text

    if args.log_command == "info":
        text, ok = log_info_text(args.file)
        out.write(text)
        return 0 if ok else 1
    if args.log_command == "export":
        return _export(args, out, err)
    rep = recover(args.src, args.dst)
    n = sum(rep["messages"].values())
    if not n:
        err.write(f"trms-rt log recover: no whole message in {args.src}; {args.dst} not written\n")
        return 1
    out.write(
        f"recovered {n} messages into {args.dst} (indexed): "
        + (", ".join(f"{t} {k}" for t, k in sorted(rep["messages"].items())) or "none")
        + f"; truncated tail dropped: {'yes' if rep['truncated_tail'] else 'no'}\n"
    )
    for damage in rep["damaged_chunks"]:
        err.write(f"trms-rt log recover: left out: {damage}\n")
    return 0 if n else 1


def _export(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.errors import require_extra
    from trms_rt.logs.logread import check_mcap
    from trms_rt.offline.export import MAX_TRIAL, export_log

    check_mcap(args.file)
    suffix = args.out.suffix.lower()
    if suffix == ".parquet":
        require_extra("pyarrow", "export", "trms-rt log export to .parquet")
    sides = [args.out.with_name(args.out.stem + s) for s in ("-summaries.jsonl", "-config.yaml")]
    for p in [args.out, *(sides if suffix == ".csv" else [])]:
        check_new_file("-o", p)
    tables = export_log(args.file, args.out, args.trial)
    for problem in tables.problems:
        err.write(f"trms-rt log export: skipped: {args.file}: {problem}\n")
    if tables.unusable:
        err.write(
            f"trms-rt log export: skipped: {tables.unusable} /trms/cycle message(s) without a trial number 1.."
            f"{MAX_TRIAL} (not a trms-rt run's)\n"
        )
    missing = sorted(set(args.trial or ()) - tables.trials)
    if missing:
        err.write(f"trms-rt log export: no cycle of trial(s) {', '.join(map(str, missing))} in {args.file}\n")
    if not tables.rows:
        err.write(f"trms-rt log export: no cycle found in {args.file}; {args.out} holds only the header\n")
    out.write(
        f"wrote {args.out}: {tables.rows} cycles of {len(tables.trials)} trial(s)"
        + (f" (trials {min(tables.trials)}..{max(tables.trials)})" if tables.trials else "")
        + (
            f", beside it {sides[0].name}" + (f" and {sides[1].name}" if tables.config_yaml else "")
            if suffix == ".csv"
            else ""
        )
        + "\n"
    )
    return 1 if tables.problems or tables.unusable or missing or not tables.rows else 0


def cmd_report(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.errors import require_extra
    from trms_rt.offline.report import write_report

    require_extra("matplotlib", "report", "trms-rt report")
    files, data = write_report(args.file, args.out, args.trial)
    for problem in data["problems"]:
        err.write(f"trms-rt report: warning: {args.file}: {problem}\n")
    for f in files:
        out.write(f"{f}\n")
    return 0


def fit_lines(ident, cfg, n_runs: int, seconds: float) -> list[str]:
    """What identify prints of a fit: each knob with its interval, the replay error and the verdict."""
    fit, before, after = ident.fit, ident.before, ident.after
    verdict = "fits" if ident.fits else "does not fit"
    reverse = str(fit.reverse_thrust_scale) if fit.reverse_excited else "not fitted (the tail hardly ran in reverse)"
    cable = fit.cable_stiffness_Nm_per_rad
    lines = [
        f"{n_runs} run(s), {seconds:.0f} s, {fit.samples} equation rows",
        f"  plant.inertia_scale          {fit.inertia_scale}",
        f"  plant.thrust_scale           {fit.thrust_scale}",
        f"  plant.rotor_inertia_scale    {fit.rotor_inertia_scale}",
        f"  plant.friction_scale         {fit.friction_scale}",
        f"  plant.reverse_thrust_scale   {reverse}",
        "  plant.cable_stiffness        "
        + (f"{cable} N·m/rad" if cable is not None else "not fitted (yaw spanned less than 0.3 rad)"),
        f"  command → measurement delay  {fit.total_delay_s * 1e3:.0f} ms (measurement delay "
        f"{fit.measurement_delay_s * 1e3:.0f} ms if the actuation delay is the configured "
        f"{cfg.plant.sensing.actuation_delay_s * 1e3:g} ms; the split is not observable)",
        f"  replay RMS (1 s windows): angles {before[0]:.4f} → {after[0]:.4f} rad, rotor speeds "
        f"{before[1]:.2f} → {after[1]:.2f} rad/s (nominal → fitted); yaw {after.yaw_rad:.4f}, pitch "
        f"{after.pitch_rad:.4f} rad, tail {after.tail_rad_s:.2f}, main {after.main_rad_s:.2f} rad/s",
        f"  the model's structure {verdict} these logs"
        + (
            " (each signal replays within what a rig of that structure does)"
            if ident.fits
            else ": " + "; ".join(ident.misfits) + ". Something the model lacks acts on this rig (a motor lag, another "
            "thrust curve, a drag reaction, stiction, another centre of mass: docs/design.md); the scales "
            "above are the nearest the model gets, not the rig's"
        ),
        "  no controller setting is recommended: identify fits the rig, and a controller change is judged on "
        "trials (`trms-rt evaluate`, or `trms-rt commission`: A/B trials on the rig)",
        "  intervals are statistical; the method's own bias, measured on plants with known knobs, "
        "is up to 7 % (docs/design.md)",
    ]
    if after[0] > before[0]:  # the equation-error fit is no better than what the config already says
        lines.append(
            f"  the fitted plant replays these logs no better than {cfg.source}'s (angles "
            f"{(after[0] / before[0] - 1) * 100:+.0f} %): that config already describes this rig within the "
            "method's bias; keep its plant: keys, or log `trms-rt experiment` runs and identify those"
        )
    return lines


def cmd_identify(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    import yaml

    from trms_rt.logs.logread import check_mcap
    from trms_rt.offline.identify import identify_runs
    from trms_rt.offline.logtools import logged_runs

    cfg = load_config(args.config)
    check_new_file("-o", args.out)
    runs = []
    for p in args.logs:
        check_mcap(p)  # before resolve(): a symlink loop is a message, not a RuntimeError

    def warn(text: str) -> None:
        err.write(f"trms-rt identify: warning: {text}\n")

    for path in dict.fromkeys(p.resolve() for p in args.logs):  # a log named twice counts once
        runs += logged_runs(path, cfg.control.sample_time_s, on_problem=warn)
    seconds = sum(len(r.yaw_rad) for r in runs) * cfg.control.sample_time_s
    if seconds < 5.0:
        err.write(
            f"trms-rt identify: {seconds:.1f} s of usable cycles in {len(args.logs)} log(s); give at least "
            "5 s (one trial from rest of the shipped scenario is 30 s)\n"
        )
        return 1
    ident = identify_runs(runs, cfg.plant)
    verdict = "fits" if ident.fits else "does not fit"
    header = (
        f"# trms-rt identify: {len(runs)} run(s), {seconds:.0f} s from {', '.join(str(p) for p in args.logs)}\n"
        f"# against the nominal plant of {cfg.source}; the model's structure {verdict} these logs"
        + ("" if ident.fits else " (a simulated rig from this overlay is not that rig: plan on it with care)")
        + f"\n# apply as an overlay of the simulated rig: {config_flags(args.config)} -c {args.out}\n"
    )
    write_new_file("-o", args.out, header + yaml.safe_dump(ident.fit.overlay(), sort_keys=False))
    lines = fit_lines(ident, cfg, len(runs), seconds)
    lines.append(f"wrote {args.out}")
    out.write("\n".join(lines) + "\n")
    return 0


REPLAY_GAP_S = 5.0  # log time without messages that replay waits at most (at 1x)


def cmd_replay(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    import math
    import time

    from trms_rt.cli.common import live_view
    from trms_rt.errors import ConfigError
    from trms_rt.logs.logread import check_mcap, iter_log

    if not (math.isfinite(args.speed) and 0.1 <= args.speed <= 1000):
        raise ConfigError(f"--speed {args.speed!r}: give a speed from 0.1 to 1000 (1 = real time)")
    if not (math.isfinite(args.wait) and 0 <= args.wait <= 3600):
        raise ConfigError(f"--wait {args.wait!r}: give 0..3600 s")
    check_mcap(args.file)
    args.live_control = False
    n = 0
    with live_view(args, None, err) as live:
        time.sleep(args.wait)
        t0_log = t0_wall = None
        last_ns = 0
        for rec in iter_log(args.file):
            if rec.is_problem:
                err.write(f"trms-rt replay: warning: {args.file}: {rec.name}\n")
            if rec.kind != "message" or not isinstance(rec.value, dict):
                continue
            if t0_log is None:
                t0_log, t0_wall, last_ns = rec.log_time_ns, time.monotonic(), rec.log_time_ns
            gap_s = (rec.log_time_ns - last_ns) / 1e9
            if gap_s > REPLAY_GAP_S:  # a pause between runs, or a crafted log (53 days): played as REPLAY_GAP_S
                err.write(f"trms-rt replay: {gap_s:.4g} s without messages in the log: played as {REPLAY_GAP_S:g} s\n")
                t0_log += rec.log_time_ns - last_ns - int(REPLAY_GAP_S * 1e9)
            last_ns = max(last_ns, rec.log_time_ns)
            due = t0_wall + (rec.log_time_ns - t0_log) / 1e9 / args.speed
            while (left := due - time.monotonic()) > 0:
                time.sleep(min(left, 0.5))
            while len(live.q) > live.q.maxlen - 64:  # a replay loses nothing: wait for the publisher
                time.sleep(0.001)
            live.message(rec.name, rec.log_time_ns, rec.value)
            n += 1
    out.write(f"replayed {n} messages of {args.file} at {args.speed:g}x\n")
    return 0


COMMANDS = {"replay": cmd_replay, "log": cmd_log, "report": cmd_report, "identify": cmd_identify}
