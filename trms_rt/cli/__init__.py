"""``trms-rt`` command line: one module per command group, helpers in :mod:`trms_rt.cli.common`.

Exit codes: 0 success, 1 the job ran but a figure failed (e.g. a trial aborted, a clause
failed), 2 bad input (config, arguments, no node).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
from collections.abc import Callable, Sequence
from typing import TextIO

from trms_rt._version import __version__
from trms_rt.cli import commission, fieldbus, logs, offline, service
from trms_rt.cli.logsetup import configure_logging
from trms_rt.errors import TrmsError, missing_dependency_message

EPILOG = """\
examples:
  trms-rt simulate -c config/trms.yaml --trials 10       the paper's experiment, offline
  trms-rt simulate -c config/trms.yaml --ilc p_type      the paper's P-type law (eq. 30)
  trms-rt simulate -c config/trms.yaml --json > t.jsonl  one JSON object per trial
  trms-rt design -c config/trms.yaml                     A, Â, B̂, ρ(Φ), ‖Φ‖₂ and checks
  trms-rt check-config config/trms.yaml                  every problem of a config at once
  trms-rt node-check --interface socketcan --channel can0  is the rig's I/O node conformant?
"""

GROUPS = (offline, commission, fieldbus, logs, service)  # each: add_parsers(sub) and COMMANDS
COMMANDS: dict[str, Callable[[argparse.Namespace, TextIO, TextIO], int]] = {
    name: cmd for group in GROUPS for name, cmd in group.COMMANDS.items()
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (also used to render ``--help``)."""
    parser = argparse.ArgumentParser(
        prog="trms-rt",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EPILOG,
        description="Model-free feedback linearisation (eq. 14, 24) and iterative learning control "
        "(eq. 30) for the Twin Rotor MIMO System.",
    )
    parser.add_argument("--version", action="version", version=f"trms-rt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in GROUPS:
        group.add_parsers(sub)
    return parser


def main(argv: Sequence[str] | None = None, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Entry point of the ``trms-rt`` console script; returns the exit code."""
    out = out or sys.stdout
    err = err or sys.stderr
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):  # usage and --help go where told
            args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a bad argument (2, message printed)
        return exc.code if isinstance(exc.code, int) else 2
    configure_logging(err)
    try:
        return COMMANDS[args.command](args, out, err)
    except TrmsError as exc:
        err.write(f"trms-rt {args.command}: {exc}\n")
        return 2
    except BrokenPipeError:  # `trms-rt simulate --json | head -1`: the reader has what it wanted
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
        except (OSError, ValueError):
            pass
        return 141  # as a shell reports a command ended by SIGPIPE
    except OSError as exc:  # a file or device the user named (permissions, full disk, not a directory)
        where = f"{exc.filename}: " if exc.filename else ""
        err.write(f"trms-rt {args.command}: {where}{exc.strerror or exc}\n")
        return 2
    except KeyboardInterrupt:
        err.write(f"\ntrms-rt {args.command}: interrupted\n")
        return 130
    except ModuleNotFoundError as exc:  # a dependency missing from this interpreter (a venv without them)
        missing = missing_dependency_message(exc.name or "")
        if missing is None:
            return _unexpected(args.command, exc, err)
        err.write(f"trms-rt {args.command}: {missing}\n")
        return 2
    except Exception as exc:  # a bug met by some input: one line for the user, the traceback for a report
        return _unexpected(args.command, exc, err)


def _unexpected(command: str, exc: BaseException, err: TextIO) -> int:
    """One line for the user, the traceback for a bug report (with TRMS_RT_DEBUG=1); exit code 2."""
    logging.getLogger(__name__).debug("unexpected error", exc_info=exc)
    err.write(
        f"trms-rt {command}: unexpected error {type(exc).__name__}: {str(exc)[:200]}; "
        "this is a bug: rerun with TRMS_RT_DEBUG=1 for the traceback and report it\n"
    )
    if os.environ.get("TRMS_RT_DEBUG"):
        import traceback

        traceback.print_exception(exc, file=err)
    return 2
