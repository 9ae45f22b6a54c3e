"""``simulate``, ``design``, ``check-config``, ``show-config``: the commands that need no bus."""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from trms_rt.cli.common import (
    TRIALS,
    bus_overrides,
    check_new_file,
    config_arg,
    config_flags,
    int_arg,
    loop_for,
    optional_recorder,
    path_arg,
    realtime_setup,
    run_and_print,
    seconds_arg,
    text_arg,
    with_log_status,
    write_new_file,
)
from trms_rt.config import config_errors, load_config
from trms_rt.errors import LogError, TrmsError
from trms_rt.offline.variants import CORNERS, GROUPS, PLANTS


def add_parsers(sub) -> None:
    """Add this module's commands to the ``trms-rt`` sub-command parser."""
    _add_experiment(sub)
    _add_evaluate(sub)
    _add_tune(sub)
    _add_init(sub)
    _add_simulate(sub)
    _add_config_tools(sub)


def _add_experiment(sub) -> None:
    """Add the identification experiment."""
    exp = sub.add_parser("experiment", help="identification experiment: held poses in closed loop, logged")
    expsub = exp.add_subparsers(dest="experiment", required=True, metavar="KIND")
    ident = expsub.add_parser(
        "ident",
        help="run the identification experiment and log it for `trms-rt identify`",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="One trial of --seconds whose reference is a sequence of held poses (ramp 2.5 s, hold 5 s, "
        "within ±--amplitude [yaw, pitch] rad, after 6 s at the start pose), tracked by the controller with its supervision, "
        "limits and logging: the rotors change speed at every move and hold the beam at several "
        "angles. On the emulator (--backend sim, default) or the rig's node (--backend can). Then "
        "`trms-rt identify OUT.mcap -o rig.yaml`.",
        epilog="example:\n  trms-rt experiment ident -c config/trms.yaml --log ident.mcap --seconds 90\n"
        "  trms-rt identify ident.mcap -c config/trms.yaml -o rig.yaml",
    )
    config_arg(ident)
    ident.add_argument("--log", type=path_arg, required=True, metavar="OUT.mcap", help="the log (new file)")
    ident.add_argument("--seconds", type=seconds_arg, default=90.0, help="length of the experiment (default 90 s)")
    ident.add_argument(
        "--amplitude",
        type=float,
        nargs=2,
        default=(0.5, 0.35),
        metavar=("YAW", "PITCH"),
        help="pose range ± rad (default 0.5 0.35; within the trial's soft limits)",
    )
    ident.add_argument("--backend", choices=("sim", "can"), default="sim", help="sim (default) or can (a node)")
    ident.add_argument("--channel", type=text_arg, help="with --backend can: override bus.channel")
    ident.add_argument("--interface", type=text_arg, help="with --backend can: override bus.interface")
    ident.add_argument("--mode", choices=("lockstep", "realtime"), help="with --backend can: override emulator.mode")


def _add_evaluate(sub) -> None:
    """Add evaluate: a config over plant variants × seeds."""
    ev = sub.add_parser(
        "evaluate",
        help="run a config over plant variants x seeds and print how robust it is",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run --trials offline trials of the config (layers: -c again) on each plant of --plants x "
        "--seeds noise seeds, on a local process pool (--workers) or a Dask cluster (--scheduler), and print one "
        "row per plant: each step's median settling ratio to its minimum-time bound and the share of scored "
        "trials within 1.5x, the worst overshoot, aborted trials, the most rejected updates in a run and the "
        "yaw learning error's fall. The controller's model is the config's nominal plant; the plant is the "
        "rig. Exit 1 if a trial aborted.\n\nplants: " + ", ".join(PLANTS) + "\ngroups: " + ", ".join(GROUPS),
        epilog="examples:\n  trms-rt evaluate -c config/trms.yaml --plants structural --seeds 8\n"
        "  trms-rt evaluate -c config/trms.yaml -c rig.yaml --plants 'nominal,motor lag 30 ms' --json\n"
        "  trms-rt evaluate --plants all --scheduler tcp://127.0.0.1:8786",
    )
    config_arg(ev)
    ev.add_argument(
        "--plants",
        default="all",
        help="a group (corners, structural, combined, all; default all) or names joined by ','",
    )
    ev.add_argument("--seeds", type=int_arg(1, 1000), default=8, help="noise seeds per plant (default 8)")
    ev.add_argument(
        "--first-seed", type=int_arg(0, 2**32 - 1), help="the first seed (default plant.seed of the config)"
    )
    ev.add_argument("--trials", type=int_arg(1, 1000), default=10, help="trials per run (default 10)")
    ev.add_argument("--score-from", type=int_arg(1, 1000), default=6, help="first scored trial (default 6)")
    ev.add_argument(
        "--workers",
        type=int_arg(1, 256),
        default=os.cpu_count() or 1,
        help="local worker processes (default: the CPU count)",
    )
    ev.add_argument(
        "--scheduler", type=text_arg, metavar="ADDR", help="a Dask scheduler (tcp://HOST:PORT) instead of --workers"
    )
    ev.add_argument("--json", action="store_true", help="one JSON object per plant instead of the table")


def _add_tune(sub) -> None:
    """Add tune: the robust search."""
    tun = sub.add_parser(
        "tune",
        help="robust search of inner-loop, actuator and ILC settings over plants x seeds (Optuna)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Search the settings of trms_rt.offline.tuning.SPACE (rate and disturbance filters, speed gains, "
        "ILC change weights and Q-filters) with Optuna (TPE), each candidate scored on trials "
        "--score-from.. of --trials offline trials over the plant corners x --seeds noise seeds: "
        "the mean excess of each step's median settling ratio over its goal (pitch@0 1.25, later "
        "pitch 1.05, yaw 1.5), +10 per abort, +0.5 per rejected update beyond the first. "
        "Evaluations run on a local process pool (--workers) or a Dask cluster (--scheduler). "
        "Every candidate is appended to --results (CSV); --resume continues from it. The best "
        "settings are written as a config overlay to -o.\n\n"
        "corners: " + ", ".join(CORNERS),
        epilog="examples:\n  trms-rt tune -c config/trms.yaml --budget 40 --workers 2 -o tuned.yaml\n"
        "  trms-rt tune --scheduler tcp://127.0.0.1:8786 --results runs.csv --resume -o tuned.yaml",
    )
    config_arg(tun)
    tun.add_argument("-o", "--out", type=path_arg, required=True, metavar="tuned.yaml", help="best settings (new file)")
    tun.add_argument("--results", type=path_arg, default=Path("tune-results.csv"), help="CSV of every candidate")
    tun.add_argument("--resume", action="store_true", help="continue the study in --results")
    tun.add_argument(
        "--plot",
        type=path_arg,
        metavar="PNG",
        help="also draw the study (score per candidate, best settings within the space) into this new file",
    )
    tun.add_argument("--budget", type=int_arg(1, 100_000), default=30, help="candidates in all (default 30)")
    tun.add_argument("--trials", type=int_arg(1, 1000), default=10, help="trials per evaluation (default 10)")
    tun.add_argument("--score-from", type=int_arg(1, 1000), default=6, help="first scored trial (default 6)")
    tun.add_argument("--seeds", type=int_arg(1, 1000), default=2, help="noise seeds per plant (default 2)")
    tun.add_argument(
        "--plants", default="corners", help="a group (corners, structural, combined, all) or plant names joined by ','"
    )
    tun.add_argument(
        "--workers",
        type=int_arg(1, 256),
        default=os.cpu_count() or 1,
        help="local worker processes (default: the CPU count)",
    )
    tun.add_argument(
        "--scheduler", type=text_arg, metavar="ADDRESS", help="a dask.distributed scheduler (tcp://host:port) instead"
    )


def _add_init(sub) -> None:
    """Add init: the shipped config into a directory."""
    ini = sub.add_parser(
        "init",
        help="write the shipped config and DBC into a directory, to edit for a rig",
        description="Write trms.yaml and trms.dbc (the shipped config and its DBC) into DIR, "
        "created if missing. Existing files are never overwritten. Then edit "
        "DIR/trms.yaml and pass it with -c; `trms-rt check-config DIR/trms.yaml` "
        "lists every problem.",
    )
    ini.add_argument("dir", type=path_arg, metavar="DIR")


def _add_simulate(sub) -> None:
    """Add simulate: trials offline (or on a node)."""
    sim = sub.add_parser(
        "simulate",
        help="run N trials offline on the plant model, faster than real time",
        description="Run N trials of the configured scenario in-process (plant model with "
        "quantised encoders, rotor dynamics and voltage limits), learning "
        "between trials, and print a per-trial table.",
    )
    config_arg(sim)
    sim.add_argument("-n", "--trials", type=TRIALS, default=10, help="number of trials (default 10)")
    sim.add_argument("--ilc", choices=("p_type", "norm_optimal"), help="override ilc.law from the config")
    sim.add_argument("--seed", type=int_arg(0, 2**32 - 1), help="override plant.seed (sensor noise), 0..2^32-1")
    sim.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object per trial on stdout (keys in README) instead of the table",
    )
    sim.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    sim.add_argument("--log", type=path_arg, metavar="FILE.mcap", help="log every cycle, summaries and events to MCAP")
    sim.add_argument(
        "--backend",
        choices=("sim", "can"),
        default="sim",
        help="sim: plant in-process (default); can: the I/O node on bus.channel (e.g. an emulator)",
    )
    sim.add_argument("--channel", type=text_arg, help="with --backend can: override bus.channel")
    sim.add_argument("--interface", type=text_arg, help="with --backend can: override bus.interface")
    sim.add_argument("--mode", choices=("lockstep", "realtime"), help="with --backend can: override emulator.mode")


def _add_config_tools(sub) -> None:
    """Add design, show-config and check-config."""
    des = sub.add_parser(
        "design",
        help="print the designed model and the ILC convergence checks",
        description="Print A, Â, B̂, eig(A), ρ(Φ) of eq. 35 (Theorem 2) and the lifted 2-norm "
        "(monotonic convergence) for the configured law, and whether each holds.",
    )
    config_arg(des)
    des.add_argument("--json", action="store_true", help="machine-readable output")

    show = sub.add_parser(
        "show-config",
        help="print the effective config as commented YAML",
        description="Print the config (all defaults filled in) as YAML with every key's "
        "unit, allowed values and default; a template for a new config file.",
    )
    config_arg(show, default=[], help_text="config to show, again for overlays (default: built-in defaults)")

    chk = sub.add_parser(
        "check-config",
        help="validate a config file and list every problem",
        description="Validate a config file; print every problem with its key, the value "
        "and what is allowed. Exit 0 when valid, 2 otherwise.",
    )
    chk.add_argument(
        "file", type=path_arg, nargs="+", metavar="FILE", help="YAML config to check; more: overlays on it, in order"
    )


def cmd_simulate(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.runtime.trials import with_overrides

    return _run_trials(with_overrides(load_config(args.config), args.ilc), args, out, err)


def _run_trials(cfg, args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    """``args.trials`` trials of ``cfg`` on ``args.backend``, logged to ``args.log``, printed."""
    with optional_recorder(
        cfg, args.log, err, realtime=args.backend == "can" and cfg.emulator.mode == "realtime"
    ) as recorder:
        code = _trials_logged_to(recorder, cfg, args, out, err)
    return with_log_status(code, recorder)


def _trials_logged_to(recorder, cfg, args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    """The trials of :func:`_run_trials` with ``recorder`` (or None) open."""
    from trms_rt.planning.planner import planner_for
    from trms_rt.runtime.trials import TrialRun, iterate_trials

    if args.backend == "sim":
        with planner_for(cfg) as planner:
            trials = iterate_trials(cfg, args.trials, TrialRun(seed=args.seed, recorder=recorder, planner=planner))
            return run_and_print(cfg, trials, args, out, err)
    from trms_rt.backends import backend_class

    cfg = bus_overrides(cfg, args)
    backend = backend_class(args.backend)(cfg)
    try:
        with realtime_setup(cfg, backend.realtime), planner_for(cfg) as planner:
            return run_and_print(
                cfg,
                iterate_trials(
                    cfg,
                    args.trials,
                    TrialRun(backend=backend, recorder=recorder, loop=loop_for(cfg, backend), planner=planner),
                ),
                args,
                out,
                err,
                extra=f" over {cfg.bus.interface}:{cfg.bus.channel} ({cfg.emulator.mode})",
            )
    finally:
        backend.close()


def _matrix(out: TextIO, name: str, m: list) -> None:
    out.write(f"{name} =\n")
    for row in m:
        out.write("  [" + " ".join(f"{v:11.4g}" for v in row) + "]\n")


def cmd_design(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.offline.convergence import convergence_report

    cfg = load_config(args.config)
    rep = convergence_report(cfg)
    if args.json:
        out.write(json.dumps(rep, indent=2) + "\n")
        return 0
    ok = {True: "holds", False: "DOES NOT HOLD"}
    out.write(
        f"designed model (eq. 16), Γ1 = diag{cfg.control.gamma1}, Γ2 = diag{cfg.control.gamma2}; "
        f"outer loop T = {rep['period_s']:g} s, N = {rep['samples_per_trial']}\n"
    )
    _matrix(out, "A", rep["A"])
    _matrix(out, "Â = e^{A T}", rep["A_hat"])
    _matrix(out, "B̂ = ∫ e^{A s} B ds", rep["B_hat"])
    out.write(
        "eig(A) = "
        + ", ".join(f"{r:.3g}{i:+.3g}j" for r, i in rep["eig_A"])
        + f"   A Hurwitz: {ok[rep['A_hurwitz']]}\n\n"
    )
    for name, v in rep["axes"].items():
        out.write(
            f"{name:5s}: C B̂ = {v['CB_hat']:.4g}; P-type K = {v['p_type_gain']:g}: "
            f"ρ(Φ) = |1 − C B̂ K| = {v['p_type_rho_phi']:.4f}, ‖Φ‖₂ = {v['p_type_phi_2norm']:.4g}\n"
        )
        out.write(
            f"       {rep['law']}: learning map ρ = {v['law_learning_map_rho']:.4f}, "
            f"‖·‖₂ = {v['law_learning_map_2norm']:.4f}; error map ρ = {v['law_error_map_rho']:.4f}, "
            f"‖·‖₂ = {v['law_error_map_2norm']:.4f}\n"
        )
    out.write(f"\nTheorem 2 (P-type Φ Schur): {ok[rep['theorem2_p_type_schur']]}\n")
    out.write(f"P-type monotonic (‖Φ‖₂ < 1): {ok[rep['p_type_monotonic']]}\n")
    out.write(f"{rep['law']} converges on the designed model (ρ < 1): {ok[rep['law_converges']]}\n")
    out.write(f"{rep['law']} monotonic on the designed model (‖·‖₂ ≤ 1): {ok[rep['law_monotonic']]}\n")
    return 0


def cmd_check_config(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.errors import ConfigError
    from trms_rt.protocol.codec import Protocol

    problems = config_errors(args.file)
    if not problems:  # the DBC and a CSV reference are part of the config: checked against what it needs
        from trms_rt.runtime.trials import make_scenario

        try:
            cfg = load_config(args.file)
            Protocol.for_config(cfg)
            make_scenario(cfg)
        except ConfigError as exc:  # the DBC's findings, or the scenario's: one line each
            problems = exc.problems
        except TrmsError as exc:
            problems = [str(exc)]
    name = " + ".join(str(f) for f in args.file)
    if not problems:
        out.write(f"{name}: OK\n")
        return 0
    err.write(f"{name}: {len(problems)} problem(s)\n")
    for p in problems:
        err.write(f"  {p}\n")
    return 2


CONFIG_HEADER = """\
# trms-rt configuration. Units are in the key names or in the comment after each value;
# each comment also gives the allowed range and the built-in default.
# Axis order is always [yaw, pitch]; rotor order [tail, main] (tail drives yaw).
# Validate with: trms-rt check-config FILE   Regenerate a template: trms-rt show-config"""


def cmd_show_config(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.config import Config, render_yaml

    cfg = load_config(args.config) if args.config else Config()
    out.write(render_yaml(cfg, header=CONFIG_HEADER))
    return 0


def cmd_init(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from trms_rt.cli.common import DATA

    names = ("trms.yaml", "trms.dbc")
    if args.dir.exists() and not args.dir.is_dir():
        err.write(f"trms-rt init: {args.dir} exists and is not a directory; give a directory\n")
        return 2
    if args.dir.is_symlink() and not args.dir.exists():
        err.write(f"trms-rt init: {args.dir} is a symlink to nothing; give a directory (or make the one it names)\n")
        return 2
    taken = [n for n in names if (args.dir / n).exists() or (args.dir / n).is_symlink()]
    if taken:
        err.write(
            f"trms-rt init: {', '.join(str(args.dir / n) for n in taken)} already exist(s); nothing written "
            "(files are never overwritten: choose another directory or move them away)\n"
        )
        return 2
    from trms_rt.newfile import write_new

    args.dir.mkdir(parents=True, exist_ok=True)
    for n in names:
        try:
            write_new(args.dir / n, (DATA / n).read_bytes())  # never over a file made since the check above
        except FileExistsError:
            err.write(f"trms-rt init: {args.dir / n} appeared while init ran; it was left as it is\n")
            return 2
    out.write(
        f"wrote {args.dir / names[0]} and {args.dir / names[1]}; edit them for your rig, then "
        f"`trms-rt check-config {args.dir / names[0]}` and `trms-rt simulate -c {args.dir / names[0]}`\n"
    )
    return 0


class _LocalPool:
    """tune's evaluations on a local process pool (``concurrent.futures``)."""

    def __init__(self, executor: Any, fn: Callable[..., Any]):
        self._executor, self._fn = executor, fn

    def submit(self, task: Any) -> Any:
        return self._executor.submit(self._fn, task)

    def wait_first(self, futures: list[Any]) -> None:
        from concurrent.futures import FIRST_COMPLETED, wait

        wait(futures, return_when=FIRST_COMPLETED)


class _DaskPool:
    """tune's evaluations on a Dask cluster (``dask.distributed``)."""

    def __init__(self, client: Any, fn: Callable[..., Any]):
        self._client, self._fn = client, fn

    def submit(self, task: Any) -> Any:
        return self._client.submit(self._fn, task, pure=False)

    def wait_first(self, futures: list[Any]) -> None:
        from distributed import wait

        wait(futures, return_when="FIRST_COMPLETED")


def _evaluation_pool(args: argparse.Namespace, what: str) -> tuple[Any, int, str, Callable[[], None]]:
    """(pool, evaluations in parallel, where they run, close) for ``--workers`` or ``--scheduler``."""
    from trms_rt.errors import require_extra
    from trms_rt.offline.tuning import evaluate

    if args.scheduler:
        require_extra("distributed", "tune", what)
        from distributed import Client

        client = Client(args.scheduler, timeout=10)
        workers = client.scheduler_info()["workers"]
        parallel = max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))
        return (
            _DaskPool(client, evaluate),
            parallel,
            f"dask scheduler {args.scheduler} ({len(workers)} workers, {parallel} threads)",
            client.close,
        )
    from concurrent.futures import ProcessPoolExecutor

    executor = ProcessPoolExecutor(args.workers)
    return _LocalPool(executor, evaluate), args.workers, f"{args.workers} local worker process(es)", executor.shutdown


def cmd_evaluate(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    import json
    import time

    from trms_rt.config import load_config_mapping
    from trms_rt.errors import ConfigError
    from trms_rt.offline.evaluator import rows_by_plant, run_all, table
    from trms_rt.offline.tuning import Evaluation
    from trms_rt.offline.variants import plant_names

    cfg = load_config(args.config)
    base, _ = load_config_mapping(args.config)
    if cfg.plant.fmu.file:
        err.write(
            f"trms-rt evaluate: warning: the rig is the FMU {cfg.plant.fmu.file}: the scale and structure variants "
            "do not change it (only plant.sensing and the dead zone act on an FMU rig)\n"
        )
    try:
        plants = plant_names(args.plants)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if args.score_from > args.trials:
        raise ConfigError(f"--score-from {args.score_from} is after the last trial (--trials {args.trials})")
    first = cfg.plant.seed if args.first_seed is None else args.first_seed
    seeds = [first + i for i in range(args.seeds)]
    tasks = [Evaluation(0, base, {}, p, s, args.trials, args.score_from) for p in plants for s in seeds]
    pool, _, where, close = _evaluation_pool(args, "trms-rt evaluate --scheduler")
    err.write(
        f"trms-rt evaluate: {cfg.source} on {len(plants)} plant(s) x {len(seeds)} seed(s) x {args.trials} trial(s) "
        f"on {where}\n"
    )
    t0 = time.perf_counter()
    show = err.isatty()

    def progress(done: int, total: int) -> None:
        line = f"{done}/{total} runs  {time.perf_counter() - t0:.0f} s"
        if show:
            err.write("\r" + line.ljust(40))
        elif done == total or done % max(1, total // 10) == 0:
            err.write(line + "\n")

    try:
        outcomes = run_all(tasks, pool, progress)
    finally:
        close()
    if show:
        err.write("\n")
    rows = rows_by_plant(outcomes, plants)
    if args.json:
        for r in rows:
            out.write(json.dumps(r.as_dict()) + "\n")
    else:
        out.write(table(rows, args.trials, args.score_from))
        out.write(f"{len(tasks)} runs in {time.perf_counter() - t0:.1f} s wall on {where}\n")
    return 1 if any(r.aborted or r.invalid for r in rows) else 0


def cmd_tune(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    import time

    import yaml

    from trms_rt.errors import ConfigError, require_extra
    from trms_rt.offline.tuning import params_overlay, run_study

    require_extra("optuna", "tune", "trms-rt tune")
    from trms_rt.config import load_config_mapping

    cfg = load_config(args.config)  # validates the layers (and the DBC path) once, up front
    base, _ = load_config_mapping(args.config)  # file paths absolute: evaluations run anywhere
    from trms_rt.offline.variants import plant_names

    try:
        corners = plant_names(args.plants)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if args.score_from > args.trials:
        raise ConfigError(f"--score-from {args.score_from} is after the last trial (--trials {args.trials})")
    check_new_file("-o", args.out)
    if not args.results.parent.is_dir():
        raise LogError(
            f"--results {args.results}: directory {args.results.parent} does not exist; "
            "give a file in an existing directory"
        )
    if args.plot is not None:
        require_extra("matplotlib", "report", "trms-rt tune --plot")
        check_new_file("--plot", args.plot)
    if args.results.exists() and not args.results.is_file():  # a directory, a FIFO (opening it would wait forever)
        raise LogError(f"--results {args.results}: is not a regular file; give a CSV file of `trms-rt tune` results")
    if args.results.exists() and args.results.stat().st_size and not args.resume:
        raise LogError(f"--results {args.results}: exists; add --resume to continue that study, or give a new file")
    seeds = [cfg.plant.seed + i for i in range(args.seeds)]
    pool, parallel, where, close = _evaluation_pool(args, "trms-rt tune --scheduler")
    show = err.isatty()
    t0 = time.perf_counter()

    def progress(n: int, total: int, score: float, best: float) -> None:
        line = f"candidate {n}/{total}  score {score:.4f}  best {best:.4f}  {time.perf_counter() - t0:.0f} s"
        if show:
            err.write("\r" + line.ljust(70))
            err.flush()
        elif n == total or n % 10 == 0:
            err.write(line + "\n")

    err.write(
        f"trms-rt tune: {args.budget} candidate(s) x {len(corners)} plant(s) x {len(seeds)} seed(s) x "
        f"{args.trials} trial(s) on {where}; results in {args.results}\n"
    )
    try:
        best, score, evaluated = run_study(
            base,
            corners,
            seeds,
            args.trials,
            args.score_from,
            args.budget,
            args.results,
            pool,
            resume=args.resume,
            progress=progress,
            parallel=parallel,
        )
    finally:
        close()
    if show:
        err.write("\n")
    wall = time.perf_counter() - t0
    overlay = params_overlay(best, base)
    text = (
        f"# trms-rt tune: best of {args.results} (score {score:.4g}); "
        f"apply as an overlay: {config_flags(args.config)} -c {args.out}\n"
    ) + yaml.safe_dump(overlay, sort_keys=False)
    try:
        write_new_file("-o", args.out, text)
    except LogError as exc:  # after hours of search: the best settings go to stdout, the study stays
        out.write(text)
        err.write(
            f"trms-rt tune: {exc}; the best settings are printed above, and the study is kept in "
            f"{args.results} (`--resume` with a new -o writes them again)\n"
        )
        return 2
    out.write(
        f"{evaluated} candidate(s) evaluated in {wall:.1f} s ({wall / max(1, evaluated):.2f} s each); "
        f"best score {score:.4g}; wrote {args.out}\n"
    )
    if args.plot is not None:
        from trms_rt.offline.tune_plot import study_plot_png

        png, _ = study_plot_png(args.results)
        write_new_file("--plot", args.plot, png)
        out.write(f"wrote {args.plot}\n")
    return 0


def ident_experiment(cfg, seconds: float, amplitude: Sequence[float], log: Path) -> tuple[Any, Path]:
    """The identification experiment's config and its reference CSV, written beside ``log`` (a new file).

    Checks ``seconds`` and ``amplitude`` [yaw, pitch] rad against the trial's soft limits first.
    """
    import dataclasses
    import io
    import math

    import numpy as np

    from trms_rt.cli.common import check_log_path
    from trms_rt.errors import ConfigError
    from trms_rt.offline.excitation import excitation_reference

    t = cfg.trial
    amp = (float(amplitude[0]), float(amplitude[1]))
    if (
        not all(math.isfinite(a) and a >= 0 for a in amp)
        or amp[0] > 0.8 * t.yaw_limit_rad
        or amp[1] > 0.8 * t.pitch_limit_rad
    ):
        raise ConfigError(
            f"--amplitude {amp}: give 0 .. 80 % of the soft limits (trial.yaw_limit_rad "
            f"{t.yaw_limit_rad:g}, trial.pitch_limit_rad {t.pitch_limit_rad:g})"
        )
    if not 1.0 <= seconds <= 3600:
        raise ConfigError(f"--seconds {seconds:g}: an identification experiment is 60..120 s; give 1 to at most 3600")
    check_log_path(log)  # before the reference is written beside it
    if log.exists() and not log.is_file():  # /dev/null: its reference would go to /dev/null-reference.csv
        raise ConfigError(
            f"--log {log}: is not a regular file; the experiment writes its reference CSV beside the log "
            "and identify reads both: give a file path such as ident.mcap"
        )
    rows = excitation_reference(seconds, t.initial_angles_rad, amp, seed=cfg.plant.seed)
    csv_path = log.with_name(log.stem + "-reference.csv")
    if csv_path.exists():
        raise ConfigError(
            f"{csv_path} exists (the experiment writes its reference there): move it or choose another --log"
        )
    text = io.StringIO()
    np.savetxt(text, rows, delimiter=",", header="t_s,yaw_rad,pitch_rad", comments="", fmt="%.6f")
    write_new_file("--log", csv_path, text.getvalue())  # beside the log; never over a file made meanwhile
    return (
        dataclasses.replace(
            cfg,
            reference=dataclasses.replace(cfg.reference, kind="csv", csv_file=str(csv_path)),
            trial=dataclasses.replace(t, duration_s=float(seconds), step_bounds=()),
            ilc=dataclasses.replace(cfg.ilc, max_saturation_share=1.0),
        ),
        csv_path,
    )


def cmd_experiment(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    cfg = load_config(args.config)
    log_was_there = args.log.exists()
    cfg, csv_path = ident_experiment(cfg, args.seconds, args.amplitude, args.log)
    amp = args.amplitude
    args.trials, args.json, args.no_progress, args.seed, args.ilc = 1, False, True, None, None
    err.write(
        f"experiment: {args.seconds:g} s of held poses within ±{amp[0]:g}/±{amp[1]:g} rad (reference "
        f"{csv_path}); log {args.log}\n"
    )
    try:
        code = _run_trials(cfg, args, out, err)
    except BaseException:
        _remove_if_empty(args.log, csv_path, log_was_there, err)
        raise
    if code == 0:
        out.write(f"next: trms-rt identify {args.log} {config_flags(args.config)} -o rig.yaml\n")
    else:
        _remove_if_empty(args.log, csv_path, log_was_there, err)
    return code


def _remove_if_empty(log: Path, csv_path: Path, log_was_there: bool, err: TextIO) -> None:
    """After a failed experiment: a log it made that holds no cycle goes, with its reference CSV.

    Left behind, both made the next run stop at "exists"; a log with cycles stays (nothing lost).
    """
    from trms_rt.errors import LogError
    from trms_rt.logs.logread import iter_log

    if log_was_there:
        return
    try:
        empty = not log.exists() or not any(r.kind == "message" and r.name == "/trms/cycle" for r in iter_log(log))
    except (LogError, OSError):
        empty = log.is_file() and log.stat().st_size < 4096  # not an MCAP file yet: nothing in it
    if not empty:
        return
    for p in (log, csv_path):
        try:
            p.unlink()
        except OSError:
            continue
    err.write(f"experiment: no cycle was logged; removed {log} and {csv_path} so that the next run can use them\n")


COMMANDS = {
    "evaluate": cmd_evaluate,
    "experiment": cmd_experiment,
    "tune": cmd_tune,
    "init": cmd_init,
    "simulate": cmd_simulate,
    "design": cmd_design,
    "check-config": cmd_check_config,
    "show-config": cmd_show_config,
}
