"""``trms-rt commission``: what a lab does with a new rig, in one command.

node-check (a node on the bus) → the identification experiment → identify → candidate configs
(:mod:`trms_rt.offline.commission`) → A/B trials of each on the rig → the best measured one is
written as ``DIR/rig.yaml`` with ``DIR/report.md``, figures and every log. Every trial is
supervised as any trial is; Ctrl-C (or SIGTERM) ends the running trial with the safe-stop ramp,
and what is done so far is written.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import shlex
import signal
import sys
from collections.abc import Iterator
from io import StringIO
from pathlib import Path
from typing import Any, TextIO

import yaml

from trms_rt.cli.common import (
    bus_overrides,
    config_arg,
    config_flags,
    int_arg,
    loop_for,
    optional_recorder,
    path_arg,
    realtime_setup,
    seconds_arg,
    step_label,
    text_arg,
    write_new_file,
)
from trms_rt.config import load_config, load_config_mapping, validate
from trms_rt.errors import ConfigError, TrmsError
from trms_rt.offline.commission import (
    Candidate,
    CommissionReport,
    Measured,
    candidates,
    choose,
    measure,
    report_markdown,
    rig_overlay,
)
from trms_rt.offline.tuning import merge
from trms_rt.offline.variants import PLANTS
from trms_rt.runtime.stops import StopKind, StopRequest


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "commission",
        help="a new rig in one command: node-check, identification, candidate configs, A/B trials, the best kept",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Commission a rig: check its node (--backend can), run the identification experiment on it, "
        "fit it (identify), build the candidate configs the fit allows (the given config; where the model's "
        "structure fits the rig, also M̄ of the fitted rig, the two-degree-of-freedom design planning on the fit, "
        "and both), run --trials A/B trials of each on the rig, and keep the one that measures best on every step "
        "(the given config unless another is better). Writes DIR/rig.yaml (an overlay: -c CFG -c DIR/rig.yaml), "
        "DIR/report.md with figures, DIR/identified.yaml (the fitted plant) and every log. Ctrl-C ends the "
        "running trial safely; what is done is kept.\n\nexit status: 0 done, 1 a step failed (node-check, "
        "a trial aborted in the given config), 2 bad input, 130 interrupted",
        epilog="examples:\n"
        "  trms-rt commission -c config/trms.yaml -o rig1/                     the emulated rig\n"
        "  trms-rt commission -c config/trms.yaml --plant 'inertia x1.3 thrust x0.8' -o corner/\n"
        "  trms-rt commission -c config/trms.yaml --backend can --channel can0 -o rig1/   the lab's rig\n"
        "then: trms-rt run -c config/trms.yaml -c rig1/rig.yaml",
    )
    config_arg(p)
    p.add_argument("-o", "--out", type=path_arg, required=True, metavar="DIR", help="a new or empty directory")
    p.add_argument("--backend", choices=("sim", "can"), default="sim", help="sim (default: the emulated rig) or can")
    p.add_argument("--channel", type=text_arg, help="with --backend can: override bus.channel")
    p.add_argument("--interface", type=text_arg, help="with --backend can: override bus.interface")
    p.add_argument("--mode", choices=("lockstep", "realtime"), help="with --backend can: override emulator.mode")
    p.add_argument(
        "--plant",
        default="nominal",
        metavar="VARIANT",
        help="with --backend sim: the emulated rig's plant (a name from `trms-rt evaluate --help`; default nominal)",
    )
    p.add_argument("--trials", type=int_arg(2, 100), default=10, help="A/B trials per candidate (default 10)")
    p.add_argument("--score-from", type=int_arg(1, 100), default=6, help="first scored trial (default 6)")
    p.add_argument(
        "--ident-seconds", type=seconds_arg, default=90.0, help="length of the identification experiment (90 s)"
    )


@dataclasses.dataclass
class _Run:
    """The commissioning's fixed inputs and its stop flag (set by a signal)."""

    args: argparse.Namespace
    given: Any  # the given config (Config), loaded and checked once
    base: dict[str, Any]  # the given config's data (all layers merged)
    source: str
    rig_plant: dict[str, Any]  # the emulated rig's plant overlay (--backend sim)
    out_dir: Path
    err: TextIO
    stop: str = ""

    def supervise(self, cycle: int, error_rad: tuple[float, float]) -> StopRequest | None:
        if self.stop:
            return StopRequest(StopKind.SAFE_STOP, f"stopped by {self.stop} (trms-rt commission)")
        return None

    def say(self, text: str) -> None:
        self.err.write(f"commission: {text}\n")
        self.err.flush()

    def check(self) -> None:
        if self.stop:
            raise _Interrupted(self.stop)


class _Interrupted(Exception):
    pass


def _config(data: dict[str, Any], source: str):
    cfg, errors = validate(data, source)
    if errors:
        raise ConfigError(f"{source}: " + "; ".join(errors[:3]))
    return cfg


def _trials(run: _Run, cfg, model, trials: int, log: Path, label: str) -> list[dict[str, Any]]:
    """``trials`` supervised trials of ``cfg`` on the rig, logged to ``log``; ``model``: the planner's."""
    from trms_rt.planning.planner import planner_for
    from trms_rt.runtime.trials import TrialRun, iterate_trials

    results: list[dict[str, Any]] = []
    realtime = run.args.backend == "can" and cfg.emulator.mode == "realtime"
    with (
        optional_recorder(cfg, log, StringIO(), realtime=realtime) as recorder,
        _rig(run, cfg) as (backend, loop),
        planner_for(cfg, model=model if cfg.settle_plan.after_trial else None) as planner,
    ):
        for r in iterate_trials(
            cfg,
            trials,
            TrialRun(backend=backend, recorder=recorder, loop=loop, supervise=run.supervise, planner=planner),
        ):
            results.append(r.as_dict())
            steps = "  ".join(f"{step_label(s)} {s.ratio:.2f}x" for s in r.steps if s.ratio is not None)
            run.say(f"{label} trial {r.trial}/{trials}{'  ABORTED' if r.aborted else ''}  {steps}")
            if run.stop:
                break
    return results


@contextlib.contextmanager
def _rig(run: _Run, cfg) -> Iterator[tuple[Any, Any]]:
    """(backend, loop) of the rig: the emulated plant in process, or the node on the bus."""
    if run.args.backend == "sim":
        yield None, None
        return
    from trms_rt.backends import backend_class

    backend = backend_class("can")(cfg)
    try:
        with realtime_setup(cfg, backend.realtime):
            yield backend, loop_for(cfg, backend)
    finally:
        backend.close()


def _on_rig(run: _Run, overlay: dict[str, Any], model_plant: dict[str, Any]):
    """(config the trials run with, config the planner's model is): the rig's plant only in the first."""
    given = merge(run.base, overlay)
    model = _config(merge(given, {"plant": model_plant}), run.source)
    if run.args.backend == "sim":
        return _config(merge(given, run.rig_plant), run.source), model
    return bus_overrides(model, run.args), model


def _node_check(run: _Run, rep: CommissionReport) -> bool:
    if run.args.backend == "sim":
        rep.steps.append(("node-check", "not run: the emulated rig has no node (`--backend can` checks the rig's)"))
        return True
    from trms_rt.cli.fieldbus import cmd_node_check

    run.say("node-check of the rig's node (3.8 s, at most 1 V forward)")
    ns = argparse.Namespace(
        config=run.args.config,
        channel=run.args.channel,
        interface=run.args.interface,
        test_voltage=None,
        time_scale=1.0,
        wait_boot=False,
        json=False,
    )
    text = StringIO()
    code = cmd_node_check(ns, text, run.err)
    (run.out_dir / "node-check.txt").write_text(text.getvalue(), encoding="utf-8")
    last = text.getvalue().strip().splitlines()[-1:] or ["no node answered"]
    rep.steps.append(("node-check", f"{last[0]} (node-check.txt)"))
    return code == 0


def _identify(run: _Run, rep: CommissionReport):
    """The identification experiment on the rig and its fit; None when it did not give one."""
    from trms_rt.cli.logs import fit_lines
    from trms_rt.cli.offline import ident_experiment
    from trms_rt.offline.identify import identify_runs
    from trms_rt.offline.logtools import logged_runs

    log = run.out_dir / "ident.mcap"
    seconds = run.args.ident_seconds
    cfg, model = _on_rig(run, {}, {})
    cfg, _ = ident_experiment(cfg, seconds, (0.5, 0.35), log)
    run.say(f"identification experiment: {seconds:g} s of held poses, log {log}")
    results = _trials(run, cfg, None, 1, log, "identification")
    run.check()
    if not results or results[0]["aborted"]:
        rep.steps.append(("identification experiment", f"aborted ({log}); nothing fitted"))
        return None
    rep.steps.append(("identification experiment", f"{seconds:g} s, log {log.name}"))
    runs = logged_runs(log, model.control.sample_time_s, on_problem=run.say)
    ident = identify_runs(runs, model.plant)
    n_s = sum(len(r.yaw_rad) for r in runs) * model.control.sample_time_s
    rep.fit_lines = fit_lines(ident, model, len(runs), n_s)
    header = f"# trms-rt identify of {log.name} (by trms-rt commission): the model's structure " + (
        "fits this rig\n" if ident.fits else "does not fit this rig: these scales are the nearest it gets\n"
    )
    write_new_file("-o", run.out_dir / "identified.yaml", header + yaml.safe_dump(ident.fit.overlay(), sort_keys=False))
    verdict = "fits" if ident.fits else "does not fit: " + "; ".join(ident.misfits)
    rep.steps.append(("identify", f"the model's structure {verdict} (identified.yaml)"))
    return ident


def _ab(run: _Run, rep: CommissionReport, cands: list[Candidate]) -> list[Measured]:
    measured: list[Measured] = []
    for k, c in enumerate(cands, start=1):
        if run.stop:
            break
        log = run.out_dir / f"ab-{k}-{c.name.replace(' ', '_')}.mcap"
        cfg, model = _on_rig(run, c.overlay, c.model_plant)
        run.say(f"A/B {k}/{len(cands)}: {c.name} ({c.why}), {run.args.trials} trials, log {log.name}")
        results = _trials(run, cfg, model, run.args.trials, log, c.name)
        if results:
            measured.append(measure(c.name, results, run.args.score_from, log.name))
            rep.measured = list(measured)
    rep.steps.append(("A/B trials", f"{len(measured)} of {len(cands)} candidate(s) on the rig"))
    return measured


def _keep(run: _Run, rep: CommissionReport, cands: list[Candidate], measured: list[Measured]) -> Measured:
    kept, why = choose(measured, run.args.trials)
    rep.choice = why
    cand = next(c for c in cands if c.name == kept.name)
    overlay = rig_overlay(cand)
    flags = config_flags(run.args.config)
    text = (
        f"# trms-rt commission, {datetime.date.today().isoformat()}, on {rep.rig}: kept {cand.name!r} ({cand.why})\n"
        f"# measured in A/B trials on the rig: DIR/report.md. Use: trms-rt run {flags} -c {run.out_dir / 'rig.yaml'}\n"
        + (yaml.safe_dump(overlay, sort_keys=False) if overlay else "{}  # the given config is what this rig keeps\n")
    )
    write_new_file("-o", run.out_dir / "rig.yaml", text)
    rep.kept = f"**{cand.name}** ({cand.why}): rig.yaml; use it as `-c {run.out_dir / 'rig.yaml'}` after {flags}."
    return kept


def _figures(run: _Run, rep: CommissionReport, kept: Measured) -> None:
    try:
        from trms_rt.offline.report import write_report

        files, _ = write_report(run.out_dir / kept.log, run.out_dir / "figures")
    except ImportError as exc:
        rep.steps.append(("figures", f"not drawn ({exc.name} is missing: pip install 'trms-rt[report]')"))
        return
    rep.figures = [str(f.relative_to(run.out_dir)) for f in files if f.suffix == ".png"]
    rep.steps.append(("figures", f"{len(rep.figures)} of the kept candidate's last trial (figures/)"))


def _prepare_dir(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(
            f"-o {out}: exists and is not an empty directory; give a new directory (nothing is overwritten)"
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"-o {out}: cannot create the directory ({exc.strerror})") from None


def _inputs(args: argparse.Namespace, err: TextIO) -> _Run:
    if args.plant not in PLANTS:
        raise ConfigError(f"--plant {args.plant[:80]!r}: not a plant variant; give one of: {', '.join(PLANTS)}")
    if args.backend == "can" and args.plant != "nominal":
        raise ConfigError("--plant: only with --backend sim (the emulated rig); on a node the rig is what it is")
    if not args.score_from <= args.trials:
        raise ConfigError(f"--score-from {args.score_from}: give at most --trials ({args.trials})")
    given = load_config(args.config)  # every layer checked, with its messages
    base, source = load_config_mapping(args.config)
    _prepare_dir(args.out)
    return _Run(args, given, base, source, PLANTS[args.plant] if args.backend == "sim" else {}, args.out, err)


def cmd_commission(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    run = _inputs(args, err)
    rig = f"the emulated rig (plant {args.plant!r})" if args.backend == "sim" else "the rig's node on the bus"
    rep = CommissionReport(" ".join(["trms-rt", *map(shlex.quote, sys.argv[1:])]) or "trms-rt commission", rig)

    def on_signal(signum: int, frame: Any) -> None:
        run.stop = signal.Signals(signum).name

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    code = 0
    try:
        code = _steps(run, rep)
    except _Interrupted as exc:
        rep.interrupted = f"by {exc}"
        code = 130
    except TrmsError as exc:
        rep.interrupted = f"a step failed: {exc}"
        raise
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        try:
            (run.out_dir / "report.md").write_text(report_markdown(rep), encoding="utf-8")
            run.say(f"report {run.out_dir / 'report.md'}" + (f" ({rep.interrupted})" if rep.interrupted else ""))
        except OSError as exc:  # a full disk: the logs written so far stay, the report is said here instead
            run.say(f"report.md could not be written ({exc.strerror}): {rep.interrupted or rep.kept or 'see the logs'}")
    out.write(f"{rep.kept or 'nothing kept: ' + (rep.interrupted or 'see the report')}\n")
    return code


def _steps(run: _Run, rep: CommissionReport) -> int:
    if not _node_check(run, rep):
        rep.interrupted = "node-check failed: fix the node (node-check.txt) before any trial"
        return 1
    run.check()
    ident = _identify(run, rep)
    gain = tuple(g * ident.input_gain_scale for g in run.given.control.input_gain_kgm2) if ident else (0.0, 0.0)
    helps = bool(ident and ident.after.angles_rad < ident.before.angles_rad)
    cands = candidates(ident.fit.overlay()["plant"] if ident else {}, bool(ident and ident.fits), gain, helps)
    measured = _ab(run, rep, cands)
    if not measured or measured[0].trials < run.args.trials:  # nothing to compare with
        run.check()
        return 1
    kept = _keep(run, rep, cands, measured)  # among what ran in full, when interrupted
    run.check()
    _figures(run, rep, kept)
    return 1 if measured[0].aborted and kept is measured[0] else 0


COMMANDS = {"commission": cmd_commission}
