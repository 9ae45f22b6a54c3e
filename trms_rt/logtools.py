"""``trms-rt log info``: what a log holds and what is wrong with it."""

from __future__ import annotations

from pathlib import Path

from trms_rt.recorder import LogContents, read_log


def check_cycles(log: LogContents) -> tuple[dict[int, int], list[str]]:
    """Cycle records per trial, and problems: samples out of order or missing."""
    per_trial: dict[int, int] = {}
    last: dict[int, int] = {}
    problems = []
    for c in log.messages.get("/trms/cycle", []):
        k, i = c["trial"], c["sample"]
        if k in last and i != last[k] + 1:
            problems.append(f"trial {k}: sample {i} follows {last[k]} (gap or disorder)")
        elif k not in last and i != 0:
            problems.append(f"trial {k}: first sample is {i}, not 0")
        last[k] = i
        per_trial[k] = per_trial.get(k, 0) + 1
    return per_trial, problems


def log_info_text(path: str | Path) -> tuple[str, bool]:
    """The ``log info`` report and whether the log is complete and consistent."""
    log = read_log(path)
    per_trial, problems = check_cycles(log)
    problems = log.problems + problems
    summaries = {s["trial"] for s in log.messages.get("/trms/trial_summary", [])}
    missing = sorted(set(per_trial) - summaries)
    if missing:
        problems.append(f"trials without a summary: {missing}")
    for e in log.messages.get("/trms/event", []):
        if e["event"] == "log_dropped":
            problems.append(f"{e['detail']['records']} record(s) dropped by a full queue")
    cycles = log.messages.get("/trms/cycle", [])
    dur = 0.0
    if cycles:
        t0, t1 = cycles[0]["timestamp"], cycles[-1]["timestamp"]
        dur = (t1["sec"] - t0["sec"]) + (t1["nsec"] - t0["nsec"]) * 1e-9
    lines = [f"{path}: {'indexed' if log.indexed else 'NOT indexed'}, trms-rt {log.metadata.get('trms-rt', {}).get('version', '?')}",
             "channels:"]
    lines += [f"  {t:24s} {len(m):8d} messages" for t, m in sorted(log.messages.items())]
    lines.append(f"trials: {len(per_trial)} ({', '.join(f'{k}: {n} cycles' for k, n in sorted(per_trial.items()))})")
    lines.append(f"duration: {dur:.2f} s of log time; attachments: {', '.join(sorted(log.attachments)) or 'none'}")
    lines.append("problems: " + ("none" if not problems else ""))
    lines += [f"  - {p}" for p in problems]
    return "\n".join(lines) + "\n", not problems
