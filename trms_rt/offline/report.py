"""``trms-rt report``: the paper's Figs. 4-11 for one trial, the convergence curve, a summary table.

Headless matplotlib (Agg). :func:`report_data` returns the arrays behind every figure, so a
test can check them against the log without looking at pixels.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from trms_rt.config import ControlConfig, parse_config_text
from trms_rt.errors import ConfigError, LogError
from trms_rt.logs.logread import iter_log, read_log


def _pairs(cycles: list[dict], key: str, names=("yaw", "pitch")) -> np.ndarray:
    try:
        return np.array([[c[key][n] for n in names] for c in cycles], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise LogError(
            f"cycle records lack numeric {key}.{'/'.join(names)}: not a trms-rt log (or one of another version)"
        ) from None


def _attached_gains(text: bytes | None) -> tuple:
    """Γ1, Γ2, M̄ of the config attached to the log (the defaults if none, or if it is not valid)."""
    ctl = ControlConfig()
    if text:
        try:
            ctl = parse_config_text(text, "attached config.yaml").control
        except ConfigError:
            pass
    return ctl.gamma1, ctl.gamma2, ctl.input_gain_kgm2


def report_data(path: str | Path, trial: int | None = None) -> dict:
    """The data of every figure, from the log.

    Returns
    -------
    dict with ``trial``, ``t_s`` (n,), arrays (n, 2) for angles, references, errors, torques,
    feedforward, disturbance estimates, input disturbances, voltages, rotor speeds and their
    derivatives, and per-trial ``convergence`` (trial, RMS and max error per axis).

    Raises
    ------
    LogError
        Not an MCAP log, no cycles, no such trial, or records that are not trms-rt's.
    """
    trials = sorted(
        {
            r.value["trial"]
            for r in iter_log(path)
            if r.kind == "message" and r.name == "/trms/cycle" and isinstance(r.value.get("trial"), int)
        }
    )
    if not trials:
        raise LogError(f"{path}: no /trms/cycle records; log a run with `trms-rt simulate --log FILE.mcap`")
    k = trials[-1] if trial is None else trial
    if k not in trials:
        raise LogError(f"--trial {k} is not in {path} (trials {trials[0]}..{trials[-1]}); pick one of those")
    log = read_log(path, keep=lambda topic, m: topic != "/trms/cycle" or m.get("trial") == k)
    cyc = log.messages["/trms/cycle"]
    try:
        t = np.array([c["t_s"] for c in cyc], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise LogError(f"{path}: cycle records lack a numeric t_s: not a trms-rt log") from None
    ts = t[1] - t[0] if len(t) > 1 else 0.01
    angles = _pairs(cyc, "angles_rad")
    rates = _pairs(cyc, "rates_rad_s")
    phi = _pairs(cyc, "disturbance_estimate")
    speeds = _pairs(cyc, "rotor_speed_rad_s", ("tail", "main"))
    gamma1, gamma2, mbar = _attached_gains(log.attachments.get("config.yaml"))
    tau_d = (phi - angles * np.asarray(gamma1) - rates * np.asarray(gamma2)) * np.asarray(mbar)
    summaries = [s for s in log.messages.get("/trms/trial_summary", []) if _summary_ok(s)]
    conv = [
        (
            s["trial"],
            s["rms_rad"]["yaw"],
            s["rms_rad"]["pitch"],
            s["max_abs_error_rad"]["yaw"],
            s["max_abs_error_rad"]["pitch"],
        )
        for s in summaries
    ]
    return {
        "trial": k,
        "t_s": t,
        "angles": angles,
        "reference": _pairs(cyc, "reference_rad"),
        "learning_reference": _pairs(cyc, "learning_reference_rad"),
        "error": _pairs(cyc, "error_rad"),
        "torque": _pairs(cyc, "torque_cmd_Nm"),
        "feedforward": _pairs(cyc, "feedforward"),
        "disturbance_estimate": phi,
        "input_disturbance": tau_d,
        "voltage": _pairs(cyc, "command", ("tail", "main")),
        "rotor_speed": speeds,
        "rotor_acceleration": np.gradient(speeds, ts, axis=0) if len(speeds) > 1 else np.zeros_like(speeds),
        "convergence": np.array(conv, dtype=float).reshape(-1, 5),
        "summaries": summaries,
        "problems": log.problems,
    }


def _summary_ok(s: dict) -> bool:
    """A trial summary with the fields the report reads (others are left out, not fatal)."""
    try:
        (
            float(s["trial"])
            + s["rms_rad"]["yaw"]
            + s["rms_rad"]["pitch"]
            + s["max_abs_error_rad"]["yaw"]
            + s["max_abs_error_rad"]["pitch"]
        )
        return (
            isinstance(s["steps"], list)
            and all(isinstance(st, dict) for st in s["steps"])
            and "update" in s
            and all(_step_cell(st) for st in s["steps"])
        )
    except (KeyError, TypeError, ValueError):
        return False


FIGURES = [
    (
        "fig04_angles.png",
        "Fig. 4: yaw and pitch angles vs reference (trial {k})",
        [("angles", "angle"), ("reference", "raw reference"), ("learning_reference", "learning reference")],
        "rad",
    ),
    ("fig05_errors.png", "Fig. 5: tracking errors, reference − angle (trial {k})", [("error", "error")], "rad"),
    ("fig06_torques.png", "Fig. 6: total commanded torques τ = M̄(μ − φ̂) (trial {k})", [("torque", "torque")], "N·m"),
    ("fig07_control.png", "Fig. 7: ILC control signal μ (trial {k})", [("feedforward", "μ")], "rad/s²"),
    (
        "fig08_disturbance_estimate.png",
        "Fig. 8: disturbance estimate φ̂, eq. 24 (trial {k})",
        [("disturbance_estimate", "φ̂")],
        "rad/s²",
    ),
    (
        "fig09_input_disturbance.png",
        "Fig. 9: input disturbance M̄(φ̂ − Γ1 q − Γ2 q̇) (trial {k})",
        [("input_disturbance", "τ_d estimate")],
        "N·m",
    ),
]


def _step_cell(st: dict) -> str:
    settle = "never" if st["settling_s"] is None else f"{st['settling_s']:.2f}"
    ratio = "" if st["ratio"] is None else f" / {st['ratio']:.2f}x"
    return f"{st['axis']}@{st['t_s']:g}s: {settle}{ratio}, {st['overshoot_pct']:.1f}%"


TITLE = "# trms-rt report: "  # summary.md's first line, then the log's file name


def _check_not_another_report(out: Path, log_name: str) -> None:
    """Refuse ``out`` when its summary.md is another log's report, or not a report at all."""
    summary = out / "summary.md"
    if not summary.is_file():
        return
    with open(summary, encoding="utf-8", errors="replace") as fh:
        first = fh.readline(500).rstrip("\n")
    if first == TITLE + log_name:
        return  # this log's report again: its files are replaced
    held = f"the report of {first[len(TITLE) :]!r}" if first.startswith(TITLE) else "a summary.md that is no report"
    raise LogError(f"-o {out}: holds {held}; nothing is written over it: give another -o (or move that one away)")


def _replace_with(dst: Path, data: bytes) -> None:
    """Put ``data`` at ``dst`` whole: a temporary file beside it, renamed over it (a symlink there is replaced, not followed)."""
    from trms_rt.newfile import temp_beside

    tmp = temp_beside(dst)
    try:
        tmp.write_bytes(data)
        os.replace(tmp, dst)
    except OSError as exc:
        raise LogError(f"-o {dst.parent}: {dst.name} cannot be written ({exc.strerror or exc})") from None
    finally:
        tmp.unlink(missing_ok=True)


def _save_figure(fig, dst: Path) -> None:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, dpi=80, format="png")
    _replace_with(dst, buf.getvalue())


def write_report(path: str | Path, out_dir: str | Path, trial: int | None = None) -> tuple[list[Path], dict]:
    """Write the PNG figures and summary.md; returns the files and the data behind them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise LogError(f"-o {out}: exists and is not a directory; give a directory for the figures")
    _check_not_another_report(out, Path(path).name)
    d = report_data(path, trial)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogError(f"-o {out}: cannot create the directory ({exc.strerror})") from None
    files = []
    k, t = d["trial"], d["t_s"]
    for name, title, series, unit in FIGURES:
        fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
        for a, axis in enumerate(("yaw", "pitch")):
            for key, label in series:
                style = {"reference": "k-", "learning_reference": "k:"}.get(key, "-")
                axes[a].plot(t, d[key][:, a], style, label=label, lw=1.2 if key == series[0][0] else 0.9)
            axes[a].set_ylabel(f"{axis} [{unit}]")
            axes[a].grid(alpha=0.3)
            axes[a].legend(loc="upper right", fontsize=8)
        axes[1].set_xlabel("t [s]")
        fig.suptitle(title.format(k=k))
        fig.tight_layout()
        _save_figure(fig, out / name)
        plt.close(fig)
        files.append(out / name)
    for name, rotor, col in (
        ("fig10_main_rotor.png", "main (vertical)", 1),
        ("fig11_tail_rotor.png", "tail (horizontal)", 0),
    ):
        fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
        axes[0].plot(t, d["rotor_speed"][:, col])
        axes[0].set_ylabel("ω [rad/s]")
        axes[1].plot(t, d["rotor_acceleration"][:, col])
        axes[1].set_ylabel("dω/dt [rad/s²]")
        axes[1].set_xlabel("t [s]")
        for ax in axes:
            ax.grid(alpha=0.3)
        fig.suptitle(f"Fig. {10 if col else 11}: {rotor} rotor speed and its derivative (trial {k})")
        fig.tight_layout()
        _save_figure(fig, out / name)
        plt.close(fig)
        files.append(out / name)
    conv = d["convergence"]
    fig, ax = plt.subplots(figsize=(8, 4))
    if len(conv):
        for col, label in ((1, "RMS yaw"), (2, "RMS pitch"), (3, "max yaw"), (4, "max pitch")):
            ax.plot(conv[:, 0], conv[:, col], "o-" if col < 3 else "s--", label=label)
    ax.set_xlabel("trial")
    ax.set_ylabel("error [rad]")
    ax.set_title("Convergence over trials (errors against the raw reference)")
    ax.grid(alpha=0.3)
    if len(conv):
        ax.legend()
    fig.tight_layout()
    _save_figure(fig, out / "convergence.png")
    plt.close(fig)
    files.append(out / "convergence.png")
    md = [
        "| trial | RMS yaw | RMS pitch | max yaw | max pitch | steps (settling s / ratio, overshoot) | update |",
        "|---:|---:|---:|---:|---:|---|---|",
    ]
    for s in d["summaries"]:
        steps = "; ".join(_step_cell(st) for st in s["steps"])
        md.append(
            f"| {s['trial']} | {s['rms_rad']['yaw']:.4f} | {s['rms_rad']['pitch']:.4f} | "
            f"{s['max_abs_error_rad']['yaw']:.4f} | {s['max_abs_error_rad']['pitch']:.4f} | {steps} | {s['update']} |"
        )
    if d["problems"]:  # a damaged or unfinished log: the figures show what could be read
        md += ["", "## Problems in the log", ""] + [f"- {p}" for p in d["problems"]]
    _replace_with(
        out / "summary.md", (f"{TITLE}{Path(path).name}\n\nFigures for trial {k}.\n\n" + "\n".join(md) + "\n").encode()
    )
    files.append(out / "summary.md")
    return files, d
