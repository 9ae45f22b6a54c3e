"""What the command modules share: argument types, config and bus overrides, the recorder, the
real-time setup, and the per-trial table. Imports nothing from the other CLI modules."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
from pathlib import Path
from typing import TextIO

from trms_rt._version import __version__
from trms_rt.logs.recorder import log_summary

log = logging.getLogger(__name__)

DATA = Path(__file__).resolve().parents[1] / "data"  # package data: the shipped config and DBC
DEFAULT_CONFIG = DATA / "trms.yaml"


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


def text_arg(text: str) -> str:
    """An argparse type: a non-empty string (an empty one would silently mean "not given")."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is empty: give a value (an option left out takes its default)")
    return text


def path_arg(text: str) -> Path:
    """An argparse type: a non-empty path (``Path('')`` would be the working directory), not ``-``.

    ``-`` conventionally means standard input or output, which no command here reads or writes:
    taken as a name it would make or look for a file called ``-``.
    """
    if text_arg(text).strip() == "-":
        raise argparse.ArgumentTypeError(
            "'-' (standard input/output) is not read or written here: give a file path (./- for a file named -)"
        )
    return Path(text)


class ConfigLayers(argparse.Action):
    """``-c FILE`` given again adds a layer: ``-c base.yaml -c overlay.yaml`` (later files win).

    The first ``-c`` replaces the default; the value is always a list of paths.
    """

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        current = getattr(namespace, self.dest)
        layers = [] if current is self.default or current is None else list(current)
        setattr(namespace, self.dest, [*layers, values])


def config_arg(p: argparse.ArgumentParser, default: list[Path] | None = None, help_text: str = "") -> None:
    """``-c/--config FILE`` (repeatable: overlays) with the shipped config as default."""
    p.add_argument(
        "-c",
        "--config",
        type=path_arg,
        action=ConfigLayers,
        default=[DEFAULT_CONFIG] if default is None else default,
        metavar="FILE",
        help=help_text
        or "YAML config (default: the shipped one; `trms-rt init DIR` writes an editable copy); "
        "again for an overlay: -c trms.yaml -c rig.yaml (later files win, each checked)",
    )


def config_flags(layers) -> str:
    """``-c A -c B`` for a message that tells the user what to run next."""
    return " ".join(f"-c {p}" for p in layers)


def bus_overrides(cfg, args):
    bus = cfg.bus
    if getattr(args, "channel", None):
        bus = dataclasses.replace(bus, channel=args.channel)
    if getattr(args, "interface", None):
        bus = dataclasses.replace(bus, interface=args.interface)
    emu = cfg.emulator
    if getattr(args, "mode", None):
        emu = dataclasses.replace(emu, mode=args.mode)
    if getattr(args, "fault", None):
        from trms_rt.emulator.faults import parse_fault

        emu = dataclasses.replace(emu, faults=emu.faults + tuple(parse_fault(f) for f in args.fault))
    return dataclasses.replace(cfg, bus=bus, emulator=emu)


def fmt_s(x: float | None) -> str:
    return "  -  " if x is None else f"{x:5.2f}"


def step_label(s) -> str:
    return f"{s.axis[0]}@{s.t_s:g}s"


def table_header(first) -> str:
    steps = "  ".join(f"{step_label(s):>16}" for s in first.steps)
    return (
        f"{'trial':>5} {'RMS yaw':>8} {'RMS pit':>8} {'max yaw':>8} {'max pit':>8} "
        f"{'learn y':>8} {'learn p':>8}  {steps}  {'sat t/m %':>9}  update"
    )


def fixed_or_exp(x: float, fixed: str, limit: float, exp: str) -> str:
    """``x`` in the ``fixed`` format, or in ``exp`` from ``limit`` on (a diverged trial's 300-digit numbers)."""
    return format(x, fixed if abs(x) < limit else exp)


def rad_cell(x: float) -> str:
    """An error in rad, 8 wide: fixed point, or exponent form past what 8.4f fits."""
    return fixed_or_exp(x, "8.4f", 1e3, "8.1e")


def table_row(r) -> str:
    cells = []
    for s in r.steps:
        ratio = "" if s.ratio is None else f"/{fixed_or_exp(s.ratio, '4.2f', 1e3, '.0e')}x"
        over = fixed_or_exp(s.overshoot_pct, "3.0f", 1e4, ".0e")
        cells.append(f"{fmt_s(s.settling_s)}{ratio:>7} {over}%")
    sat = f"{100 * r.saturation_share[0]:3.0f}/{100 * r.saturation_share[1]:<3.0f}"
    upd = "accepted" if r.update.accepted else f"rejected ({r.update.reason})"
    if r.aborted:
        upd = f"ABORTED: {r.aborted}"
    return (
        f"{r.trial:5d} "
        + " ".join(rad_cell(x) for x in (*r.rms_rad, *r.max_abs_error_rad, *r.learning_rms_rad))
        + "  "
        + "  ".join(f"{c:>16}" for c in cells)
        + f"  {sat:>9}  {upd}"
    )


def progress(out: TextIO, k: int, n: int, r) -> None:
    width = 24
    done = int(width * k / n)
    out.write(
        f"\r[{'#' * done}{'.' * (width - done)}] trial {k}/{n}  RMS yaw {r.rms_rad[0]:.4f} "
        f"pitch {r.rms_rad[1]:.4f} rad  ({r.wall_s:.2f} s)"
    )
    out.flush()


@contextlib.contextmanager
def realtime_setup(cfg, realtime: bool):
    """The loop's real-time setup (SCHED_FIFO, locked memory, ...) around a real-time run, as for ``run``.

    Nothing when ``realtime`` is false (a lockstep or offline backend, a stretched node-check).
    Entered after the log writer thread started (it must not inherit SCHED_FIFO); refused
    steps are printed, the rest is silent.
    """
    if not realtime:
        yield
        return
    from trms_rt.runtime.rtsetup import prepare_realtime

    rt = prepare_realtime(cfg.loop)
    rt.log_to(log, refused_only=True)
    try:
        yield
    finally:
        rt.release()


def loop_for(cfg, backend):
    """A wall-clock FixedRateLoop for a real-time backend, None for lockstep/offline ones."""
    if not backend.realtime:
        return None
    from trms_rt.service.session import make_loop

    return make_loop(cfg)


def check_log_path(p: Path) -> None:
    """Refuse a ``--log`` path before anything is written: a directory, a missing directory, an earlier log."""
    from trms_rt.errors import LogError

    if p.is_dir() or not p.parent.is_dir():
        raise LogError(
            f"--log {p}: {'is a directory' if p.is_dir() else f'directory {p.parent} does not exist'}; "
            "give a file path in an existing directory"
        )
    if p.is_file() and p.stat().st_size > 0:  # never over an earlier log (a device such as /dev/full is fine)
        raise LogError(f"--log {p}: exists; give a new file name (logs are never overwritten)")
    if p.is_symlink() and not p.exists():
        raise LogError(f"--log {p}: is a symlink to nowhere; give a plain file name")
    if p.exists() and not (p.is_file() or p.is_char_device()):  # a FIFO blocks the writer until a reader comes
        raise LogError(f"--log {p}: is not a file (a FIFO or a socket); give a file path in an existing directory")


def check_new_file(flag: str, p: Path) -> None:
    """Refuse an output path that exists or whose directory does not, before any work is done."""
    from trms_rt.errors import LogError

    if p.exists() or p.is_symlink() or not p.parent.is_dir():
        raise LogError(
            f"{flag} {p}: {'exists' if p.exists() or p.is_symlink() else f'directory {p.parent} does not exist'}; "
            "give a new file name in an existing directory (nothing is overwritten)"
        )


def write_new_file(flag: str, path: Path, text: str | bytes) -> None:
    """Write ``text`` (UTF-8, or bytes as they are) to ``path`` whole or not at all, never over a file that exists by then.

    :func:`trms_rt.newfile.write_new` does it; this names ``flag`` in the refusal.
    """
    from trms_rt.errors import LogError
    from trms_rt.newfile import write_new

    try:
        write_new(path, text.encode("utf-8") if isinstance(text, str) else text)
    except FileExistsError:
        raise LogError(
            f"{flag} {path}: exists (made while this ran?); nothing is overwritten: give a new name"
        ) from None
    except OSError as exc:
        raise LogError(f"{flag} {path}: cannot be written ({exc.strerror or exc}); nothing was written") from None


def start_recorder(cfg, path: Path, realtime: bool, **metadata: str):
    """A started Recorder on ``path`` with the config and the DBC attached and the log.* settings.

    ``realtime``: drop (and count) records when the queue is full instead of waiting for room.
    """
    from trms_rt.logs.recorder import Recorder

    p = Path(path)
    check_log_path(p)
    attachments = {}
    if Path(cfg.source).is_file():
        attachments["config.yaml"] = ("application/yaml", Path(cfg.source).read_bytes())
    if Path(cfg.bus.dbc_file).is_file():
        attachments["trms.dbc"] = ("text/plain", Path(cfg.bus.dbc_file).read_bytes())
    return Recorder(
        path,
        metadata={"config": str(cfg.source), **metadata},
        attachments=attachments,
        policy=cfg.log.on_error,
        queue_size=cfg.log.queue_size,
        flush_period_s=cfg.log.flush_period_s,
        wait_when_full=not realtime,
    ).start()


@contextlib.contextmanager
def optional_recorder(cfg, path: Path | None, err: TextIO, realtime: bool = False):
    """A started Recorder for ``--log FILE`` (config and DBC attached), or None."""
    if path is None:
        yield None
        return
    rec = start_recorder(cfg, path, realtime)
    try:
        yield rec
    finally:
        err.write(log_summary(path, rec.close()) + "\n")


def with_log_status(code: int, recorder) -> int:
    """``code``, or at least 1 when ``--log`` was asked for and the log failed (it is incomplete)."""
    return max(code, 1) if recorder is not None and recorder.error else code


def ratio(x: float) -> str:
    """A speed against real time that stays readable below 1× (0.04×, not 0×)."""
    return f"{x:.0f}x" if x >= 10 else f"{x:.2g}x"


def run_and_print(cfg, trials_iter, args: argparse.Namespace, out: TextIO, err: TextIO, extra: str = "") -> int:
    show = not args.no_progress and err.isatty()
    results = []
    for r in trials_iter:
        results.append(r)
        if show:
            progress(err, r.trial, args.trials, r)
        if args.json:
            out.write(json.dumps(r.as_dict()) + "\n")
            out.flush()
    if show:
        err.write("\n")
    if not args.json:
        out.write(
            f"trms-rt {__version__}  config {cfg.source}  law {cfg.ilc.law}  "
            f"{args.trials} trial(s) of {cfg.trial.duration_s:g} s\n"
        )
        out.write(
            "errors in rad against the raw reference; steps: settling s / ratio to the "
            "minimum-time bound, overshoot %\n"
        )
        out.write(table_header(results[0]) + "\n")
        for r in results:
            out.write(table_row(r) + "\n")
        wall = sum(r.wall_s for r in results)
        out.write(
            f"{len(results)} trial(s) in {wall:.2f} s wall = "
            f"{ratio(len(results) * cfg.trial.duration_s / wall)} real time{extra}\n"
        )
    return 1 if any(r.aborted for r in results) else 0


def add_live_args(p: argparse.ArgumentParser) -> None:
    """``--live [HOST:]PORT``, ``--live-control``, ``--live-public``."""
    p.add_argument(
        "--live",
        nargs="?",
        const="127.0.0.1:8765",
        metavar="[HOST:]PORT",
        help="serve a Foxglove live view (WebSocket) of every cycle, default 127.0.0.1:8765",
    )
    p.add_argument(
        "--live-control",
        action="store_true",
        help=(
            "serve: let the live view start trials, re-arm and set the learning settings (ilc.*, loop.pause_s; "
            "from the next batch); stop and estop are always offered"
        ),
    )
    p.add_argument(
        "--live-public",
        action="store_true",
        help="allow --live on a non-loopback address (prefer an SSH tunnel: ssh -L 8765:127.0.0.1:8765)",
    )
    add_live_origin_arg(p)


def add_live_origin_arg(p: argparse.ArgumentParser) -> None:
    """``--live-origin ORIGIN`` (repeatable): a browser origin whose pages may use the live view."""
    from trms_rt.logs.live_gate import DEFAULT_ALLOWED_ORIGINS

    p.add_argument(
        "--live-origin",
        action="append",
        default=None,
        metavar="ORIGIN",
        help="also let web pages from ORIGIN (scheme://host[:port]) connect to the live view; repeat for more. "
        f"Always allowed: {', '.join(DEFAULT_ALLOWED_ORIGINS)} (any port) and programs that send no Origin",
    )


@contextlib.contextmanager
def live_view(
    args: argparse.Namespace,
    recorder,
    err: TextIO,
    status=None,
    submit=None,
    cfg=None,
    settable=frozenset(),
    apply=None,
):
    """The recorder wrapped in a :class:`~trms_rt.logs.live.LiveRecorder` when ``--live`` is given.

    ``settable``/``apply``: the parameters a client may set and the callable that queues a change
    (``serve``); writable only with ``--live-control``.

    Start it before the real-time setup: its threads must not inherit SCHED_FIFO.
    """
    if getattr(args, "live", None) is None:  # an empty --live '' is an address to refuse, not "off"
        yield recorder
        return
    from trms_rt.errors import ConfigError, require_extra

    require_extra("foxglove", "live", "--live")
    from trms_rt.logs.live import LOOPBACK, LiveRecorder, config_parameters, parse_address
    from trms_rt.logs.live_gate import DEFAULT_ALLOWED_ORIGINS, origin_allowed

    try:
        host, port = parse_address(args.live)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    origins = tuple(getattr(args, "live_origin", None) or ())
    for origin in origins:
        if not origin_allowed(origin, [origin]):
            raise ConfigError(
                f"--live-origin {origin[:80]!r}: give an origin as a browser sends it, scheme://host[:port], "
                "e.g. https://app.foxglove.dev or http://localhost:8080"
            )
    if host not in LOOPBACK:
        if not args.live_public:
            raise ConfigError(
                f"--live {args.live}: {host} is not a loopback address; anyone who reaches it sees the "
                "rig (and with --live-control drives it): add --live-public, or keep 127.0.0.1 and "
                "use an SSH tunnel (ssh -L 8765:127.0.0.1:8765 LABPC)"
            )
        logging.getLogger("trms_rt.logs.live").warning(
            "trms-rt: WARNING: live view on the non-loopback address %s", host
        )
    try:
        lv = LiveRecorder(
            recorder,
            host,
            port,
            status=status,
            submit=submit,
            control=args.live_control,
            parameters=config_parameters(cfg) if cfg is not None else None,
            period_s=cfg.control.sample_time_s if cfg is not None else 0.01,
            settable=settable,
            set_parameters=apply if args.live_control else None,  # without it every parameter is read-only
            readonly_hint=(
                f"settable with serve --live-control: {', '.join(sorted(settable))}"
                if settable and not args.live_control
                else "edit the config file and restart"
            ),
            allowed_origins=(*DEFAULT_ALLOWED_ORIGINS, *origins),
        )
    except Exception as exc:  # the SDK raises its own errors for a taken port or a bad host
        raise ConfigError(f"--live {args.live}: the live view cannot listen there: {exc}") from None
    shown = f"[{host}]" if ":" in host else host
    err.write(f"live view: ws://{shown}:{lv.port} (Foxglove: Open connection → Foxglove WebSocket)\n")
    try:
        yield lv
    finally:
        lv.stop()
