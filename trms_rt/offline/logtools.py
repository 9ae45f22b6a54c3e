"""``trms-rt log info``: what a log holds and what is wrong with it, read in bounded memory."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from pathlib import Path

from trms_rt.logs.logread import LogContents, iter_log
from trms_rt.offline.identify import LoggedRun

MAX_LISTED_PROBLEMS = 20  # per kind; the rest are counted


def _int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


class CycleCheck:
    """Per-trial cycle counts and ordering problems, one message at a time."""

    def __init__(self) -> None:
        self.per_trial: dict[int, int] = {}
        self.last: dict[int, int] = {}
        self.problems: list[str] = []
        self.malformed = 0

    def add(self, c: dict) -> None:
        k, i = c.get("trial"), c.get("sample")
        if not (isinstance(k, int) and isinstance(i, int) and _int(k) and _int(i)):
            self.malformed += 1
            return
        if k in self.last and i != self.last[k] + 1:
            self._problem(f"trial {k}: sample {i} follows {self.last[k]} (gap or disorder)")
        elif k not in self.last and i > 0:  # homing cycles come first, at samples −n … −1
            self._problem(f"trial {k}: first sample is {i}, not 0 (or a homing cycle's negative sample)")
        self.last[k] = i
        self.per_trial[k] = self.per_trial.get(k, 0) + 1

    def _problem(self, text: str) -> None:
        if len(self.problems) < MAX_LISTED_PROBLEMS:
            self.problems.append(text)
        elif len(self.problems) == MAX_LISTED_PROBLEMS:
            self.problems.append("(more ordering problems not listed)")

    def all_problems(self) -> list[str]:
        extra = (
            [f"{self.malformed} /trms/cycle message(s) without whole-number trial and sample"] if self.malformed else []
        )
        return self.problems + extra


def check_cycles(log: LogContents) -> tuple[dict[int, int], list[str]]:
    """Cycle records per trial, and problems: samples out of order or missing."""
    chk = CycleCheck()
    for c in log.messages.get("/trms/cycle", []):
        chk.add(c)
    return chk.per_trial, chk.all_problems()


def _seconds(stamp: object) -> float | None:
    if isinstance(stamp, dict) and _int(stamp.get("sec")) and _int(stamp.get("nsec")):
        return stamp["sec"] + stamp["nsec"] * 1e-9
    return None


def log_info_text(path: str | Path) -> tuple[str, bool]:
    """The ``log info`` report and whether the log is complete and consistent.

    Raises
    ------
    LogError
        Not an MCAP file, or unreadable.
    """
    counts: Counter = Counter()
    chk = CycleCheck()
    problems: list[str] = []
    summaries: set = set()
    metadata: dict[str, dict] = {}
    attachments: list[str] = []
    indexed = True
    first_t = last_t = None
    for rec in iter_log(path):
        if rec.kind == "message":
            counts[rec.name] += 1
            m = rec.value
            if rec.name == "/trms/cycle":
                chk.add(m)
                t = _seconds(m.get("timestamp"))
                if t is not None:
                    first_t = t if first_t is None else first_t
                    last_t = t
            elif rec.name == "/trms/trial_summary" and _int(m.get("trial")):
                summaries.add(m["trial"])
            elif rec.name == "/trms/event" and m.get("event") == "log_dropped":
                detail = m.get("detail")
                n = detail.get("records", "?") if isinstance(detail, dict) else "?"
                problems.append(f"{n} record(s) dropped by a full queue")
        elif rec.kind == "metadata":
            metadata[rec.name] = rec.value
        elif rec.kind == "attachment":
            attachments.append(rec.name)
        else:
            indexed = indexed and rec.value is not False
            problems.append(rec.name)
    problems += chk.all_problems()
    missing = sorted(set(chk.per_trial) - summaries)
    if missing:
        problems.append(f"trials without a summary: {missing[:20]}{' ...' if len(missing) > 20 else ''}")
    dur = (last_t - first_t) if first_t is not None and last_t is not None else 0.0
    version = metadata.get("trms-rt", {}).get("version", "?")
    lines = [f"{path}: {'indexed' if indexed else 'NOT indexed'}, trms-rt {str(version)[:40]}", "channels:"]
    lines += [f"  {t[:60]:24s} {n:8d} messages" for t, n in sorted(counts.items())]
    trials = ", ".join(f"{k}: {n} cycles" for k, n in sorted(chk.per_trial.items())[:50])
    lines.append(f"trials: {len(chk.per_trial)} ({trials}{', ...' if len(chk.per_trial) > 50 else ''})")
    lines.append(
        f"duration: {dur:.2f} s of log time; attachments: {', '.join(sorted(a[:60] for a in attachments)) or 'none'}"
    )
    lines.append("problems: " + ("none" if not problems else ""))
    lines += [f"  - {p}" for p in problems]
    return "\n".join(lines) + "\n", not problems


def logged_runs(
    path: str | Path, ts_s: float, min_samples: int = 200, on_problem: Callable[[str], None] | None = None
) -> list[LoggedRun]:
    """The trials of a log as :class:`~trms_rt.offline.identify.LoggedRun` (cycles with every field finite).

    Trials shorter than ``min_samples`` cycles are left out (too short to differentiate).
    ``on_problem(text)`` hears of each problem of the file (a damaged chunk, a missing index).
    """
    import math

    import numpy as np

    rows: dict[int, list[tuple[float, ...]]] = {}
    for rec in iter_log(path):
        if rec.is_problem and on_problem is not None:
            on_problem(f"{path}: {rec.name}")
        if rec.kind != "message" or rec.name != "/trms/cycle" or not isinstance(rec.value, dict):
            continue
        m = rec.value
        try:
            row = (
                float(m["angles_rad"]["yaw"]),
                float(m["angles_rad"]["pitch"]),
                float(m["rotor_speed_rad_s"]["tail"]),
                float(m["rotor_speed_rad_s"]["main"]),
                float(m["command"]["tail"]),
                float(m["command"]["main"]),
            )
        except (KeyError, TypeError, ValueError):
            continue
        if all(math.isfinite(v) for v in row) and isinstance(m.get("trial"), int):
            rows.setdefault(m["trial"], []).append(row)
    runs = []
    for _, r in sorted(rows.items()):
        if len(r) >= min_samples:
            a = np.asarray(r, dtype=float)
            runs.append(LoggedRun(ts_s, a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5]))
    return runs
