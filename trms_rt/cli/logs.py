"""``log info``, ``log recover``, ``report``: reading what a run left."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TextIO

from trms_rt.cli.common import int_arg


def add_parsers(sub) -> None:
    """Add this module's commands to the ``trms-rt`` sub-command parser."""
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
    from trms_rt.errors import require_extra
    from trms_rt.report import write_report

    require_extra("matplotlib", "report", "trms-rt report")
    files, _ = write_report(args.file, args.out, args.trial)
    for f in files:
        out.write(f"{f}\n")
    return 0


COMMANDS = {"log": cmd_log, "report": cmd_report}
