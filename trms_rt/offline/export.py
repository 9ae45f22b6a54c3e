"""A log's cycles as named arrays with units: for MATLAB (.mat), pandas (parquet) and any tool (CSV).

``trms-rt log export`` and :func:`log_frames` (notebooks) read a log once, front to back, through
:func:`~trms_rt.logs.logread.iter_log`: a damaged chunk is skipped and said, a killed log is
read as far as it is whole. Each cycle becomes one row of :data:`COLUMNS`; a trial's rows are
one struct in .mat, one row group in parquet. CSV and parquet are written as the log is read
(memory by the chunk, not by the log); .mat is written at the end (scipy holds the arrays), at
8 bytes a value; its text columns are char matrices, a row per cycle padded with blanks (strtrim).
"""

from __future__ import annotations

import array
import csv
import json
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trms_rt.errors import LogError
from trms_rt.logs.logread import iter_log

# name, unit, where in a /trms/cycle message; the name carries the unit, as in the code (at most 31
# characters: a MATLAB field name)
COLUMNS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("trial", "1", ("trial",)),
    ("sample", "1", ("sample",)),
    ("t_s", "s", ("t_s",)),
    ("wake_ns", "ns", ("wake_ns",)),
    ("compute_us", "us", ("compute_us",)),
    ("cpu_us", "us", ("cpu_us",)),
    ("yaw_rad", "rad", ("angles_rad", "yaw")),
    ("pitch_rad", "rad", ("angles_rad", "pitch")),
    ("yaw_rate_rad_s", "rad/s", ("rates_rad_s", "yaw")),
    ("pitch_rate_rad_s", "rad/s", ("rates_rad_s", "pitch")),
    ("reference_yaw_rad", "rad", ("reference_rad", "yaw")),
    ("reference_pitch_rad", "rad", ("reference_rad", "pitch")),
    ("learning_reference_yaw_rad", "rad", ("learning_reference_rad", "yaw")),
    ("learning_reference_pitch_rad", "rad", ("learning_reference_rad", "pitch")),
    ("error_yaw_rad", "rad", ("error_rad", "yaw")),
    ("error_pitch_rad", "rad", ("error_rad", "pitch")),
    ("disturbance_est_yaw_rad_s2", "rad/s^2", ("disturbance_estimate", "yaw")),
    ("disturbance_est_pitch_rad_s2", "rad/s^2", ("disturbance_estimate", "pitch")),
    ("feedforward_yaw_rad_s2", "rad/s^2", ("feedforward", "yaw")),
    ("feedforward_pitch_rad_s2", "rad/s^2", ("feedforward", "pitch")),
    ("torque_cmd_yaw_Nm", "N*m", ("torque_cmd_Nm", "yaw")),
    ("torque_cmd_pitch_Nm", "N*m", ("torque_cmd_Nm", "pitch")),
    ("command_tail_V", "V", ("command", "tail")),  # N*m with control.actuator.output torque
    ("command_main_V", "V", ("command", "main")),
    ("rotor_speed_tail_rad_s", "rad/s", ("rotor_speed_rad_s", "tail")),
    ("rotor_speed_main_rad_s", "rad/s", ("rotor_speed_rad_s", "main")),
    ("saturated_tail", "bool", ("flags", "saturated_tail")),
    ("saturated_main", "bool", ("flags", "saturated_main")),
    ("fresh", "bool", ("flags", "fresh")),
    ("overrun", "bool", ("flags", "overrun")),
    ("frame_status", "text", ("flags", "frame_status")),
    ("fault", "text", ("flags", "fault")),
)
NAMES = [c[0] for c in COLUMNS]
UNITS = {c[0]: c[1] for c in COLUMNS}
TEXT = {c[0] for c in COLUMNS if c[1] == "text"}
FORMATS = (".mat", ".csv", ".parquet")
MAX_TEXT = 200  # characters of a text cell kept (a fault reason is a sentence)
MAX_TRIAL = 10**9  # trial numbers beyond are not a run's (and would not make a MATLAB field name)


def _value(msg: dict[str, Any], path: tuple[str, ...]) -> Any:
    v: Any = msg
    for key in path:
        v = v.get(key) if isinstance(v, dict) else None
    return v


def row_of(msg: dict[str, Any]) -> list[Any] | None:
    """One cycle message as a row of :data:`COLUMNS` (None: not a cycle of a trial).

    A number that is missing or not a number is NaN; a text cell is cut to :data:`MAX_TEXT`.
    """
    trial = msg.get("trial")
    if not isinstance(trial, int) or isinstance(trial, bool) or not 1 <= trial <= MAX_TRIAL:
        return None  # not a trial the runtime numbers (1..): another tool's message, or a forged one
    row: list[Any] = []
    for _, unit, path in COLUMNS:
        v = _value(msg, path)
        if unit == "text":
            row.append(str(v)[:MAX_TEXT] if v is not None else "")
        elif isinstance(v, int | float):  # bool among them
            row.append(float(v))
        else:
            row.append(math.nan)
    return row


@dataclass
class LogTables:
    """What :func:`read_cycles` found besides the rows: summaries, the config, the problems."""

    summaries: dict[int, dict[str, Any]] = field(default_factory=dict)
    config_yaml: str = ""
    problems: list[str] = field(default_factory=list)
    rows: int = 0
    trials: set[int] = field(default_factory=set)
    unusable: int = 0  # cycle messages without a trial number 1..MAX_TRIAL: skipped


def read_cycles(path: str | Path, trials: Iterable[int] | None, tables: LogTables) -> Iterator[list[Any]]:
    """The rows of ``path``'s cycles of ``trials`` (all when None), in log order; fills ``tables`` meanwhile."""
    wanted = None if trials is None else set(trials)
    for rec in iter_log(path):
        if rec.kind == "message" and rec.name == "/trms/cycle" and isinstance(rec.value, dict):
            row = row_of(rec.value)
            if row is None:
                tables.unusable += 1
                continue
            if wanted is not None and int(row[0]) not in wanted:
                continue
            tables.rows += 1
            tables.trials.add(int(row[0]))
            yield row
        elif rec.kind == "message" and rec.name == "/trms/trial_summary" and isinstance(rec.value, dict):
            k = rec.value.get("trial")
            if isinstance(k, int) and (wanted is None or k in wanted):
                tables.summaries[k] = rec.value
        elif rec.kind == "attachment" and rec.name == "config.yaml" and isinstance(rec.value, bytes):
            tables.config_yaml = rec.value.decode("utf-8", errors="replace")
        elif rec.is_problem:
            tables.problems.append(rec.name)


def _write_csv(rows: Iterator[list[Any]], out: Path, tables: LogTables) -> None:
    with open(out, "x", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow([f"{n} [{UNITS[n]}]" for n in NAMES])
        for row in rows:
            w.writerow([v if isinstance(v, str) else repr(v) for v in row])
    side = out.with_name(out.stem + "-summaries.jsonl")
    with open(side, "x", encoding="utf-8") as fh:
        for k in sorted(tables.summaries):
            fh.write(json.dumps(tables.summaries[k]) + "\n")
    if tables.config_yaml:
        out.with_name(out.stem + "-config.yaml").write_text(tables.config_yaml, encoding="utf-8")


PARQUET_BATCH = 6000  # rows per written batch (a minute at 100 Hz)


def _write_parquet(rows: Iterator[list[Any]], out: Path, tables: LogTables) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    fields = [pa.field(n, pa.string() if n in TEXT else pa.float64(), metadata={"unit": UNITS[n]}) for n in NAMES]
    schema = pa.schema(fields)
    tmp = out.with_name(out.name + ".part")
    try:
        _parquet_rows(pa, pq, schema, rows, tmp, tables)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _link_new(tmp, out)


def _parquet_rows(pa: Any, pq: Any, schema: Any, rows: Iterator[list[Any]], tmp: Path, tables: LogTables) -> None:
    with pq.ParquetWriter(tmp, schema) as writer:
        batch: list[list[Any]] = []
        for row in rows:
            batch.append(row)
            if len(batch) >= PARQUET_BATCH:
                writer.write_batch(_record_batch(pa, schema, batch))
                batch = []
        if batch:
            writer.write_batch(_record_batch(pa, schema, batch))
        writer.add_key_value_metadata(
            {
                "trms_rt.config_yaml": tables.config_yaml,
                "trms_rt.trial_summaries": json.dumps([tables.summaries[k] for k in sorted(tables.summaries)]),
                "trms_rt.units": json.dumps(UNITS),
            }
        )


def _record_batch(pa: Any, schema: Any, batch: list[list[Any]]) -> Any:
    cols = list(zip(*batch))
    return pa.record_batch([pa.array(c, type=f.type) for c, f in zip(cols, schema)], schema=schema)


def _link_new(tmp: Path, out: Path) -> None:
    """``tmp`` into place as ``out``, never over a file made meanwhile."""
    import os

    try:
        os.link(tmp, out)
    except FileExistsError:
        raise LogError(f"-o {out}: appeared while exporting; the export is kept in {tmp}") from None
    finally:
        if out.exists():
            tmp.unlink(missing_ok=True)


def _write_mat(rows: Iterator[list[Any]], out: Path, tables: LogTables) -> None:
    import numpy as np
    import scipy.io

    per_trial: dict[int, dict[str, Any]] = {}
    for row in rows:
        cols = per_trial.get(int(row[0]))
        if cols is None:
            cols = per_trial[int(row[0])] = {n: [] if n in TEXT else array.array("d") for n in NAMES}
        for n, v in zip(NAMES, row):
            cols[n].append(v)
    data: dict[str, Any] = {
        f"trial_{k}": {
            **{n: (_char_rows(np, v) if n in TEXT else np.frombuffer(v, dtype=float)) for n, v in c.items()},
            "summary": _mat_summary(tables.summaries.get(k, {})),
        }
        for k, c in sorted(per_trial.items())
    }
    data["trials"] = np.array(sorted(per_trial), dtype=float)
    data["units"] = dict(UNITS)
    data["config_yaml"] = tables.config_yaml
    tmp = out.with_name(out.name + ".part")
    try:
        scipy.io.savemat(tmp, data, do_compression=True, oned_as="column")
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _link_new(tmp, out)


def _char_rows(np: Any, texts: list[str]) -> Any:
    """A text column as MATLAB's char matrix: a row per cycle, blank-padded (an empty cell is one blank).

    A cell array of 360 000 strings took scipy 65 s; a char matrix under 1 s.
    """
    return np.array([t or " " for t in texts], dtype=str)


def _mat_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """A trial summary as a MATLAB struct: nested dicts flattened with '_', steps as a JSON string."""
    out: dict[str, Any] = {}
    for k, v in summary.items():
        if isinstance(v, dict):
            for k2, v2 in v.items():
                if isinstance(v2, int | float) and not isinstance(v2, bool):
                    out[f"{k}_{k2}"] = float(v2)
        elif isinstance(v, int | float):  # bool among them
            out[k] = float(v)
        elif isinstance(v, str):
            out[k] = v
        else:
            out[k] = json.dumps(v)
    return out


WRITERS: dict[str, Callable[[Iterator[list[Any]], Path, LogTables], None]] = {
    ".mat": _write_mat,
    ".csv": _write_csv,
    ".parquet": _write_parquet,
}


def export_log(path: str | Path, out: Path, trials: Iterable[int] | None = None) -> LogTables:
    """Write ``path``'s cycles (of ``trials``; all when None) to ``out``, by its suffix (:data:`FORMATS`).

    Raises
    ------
    LogError
        Not a readable MCAP file, another suffix, or ``out`` exists.
    """
    suffix = out.suffix.lower()
    if suffix not in WRITERS:
        raise LogError(f"-o {out}: give a file ending in {', '.join(FORMATS)} (MATLAB, CSV, parquet for pandas)")
    if out.exists():
        raise LogError(f"-o {out}: exists; the export never writes over a file: give a new name")
    tables = LogTables()
    WRITERS[suffix](read_cycles(path, trials, tables), out, tables)
    return tables


def log_frames(path: str | Path, trials: Iterable[int] | None = None) -> dict[int, Any]:
    """The log's cycles as one pandas DataFrame per trial (columns :data:`NAMES`; units in ``df.attrs``).

    ``df.attrs`` also holds ``"summary"`` (the trial's summary) and ``"units"``. Needs pandas.
    """
    import pandas as pd

    tables = LogTables()
    rows: dict[int, list[list[Any]]] = {}
    for row in read_cycles(path, trials, tables):
        rows.setdefault(int(row[0]), []).append(row)
    frames = {}
    for k, r in sorted(rows.items()):
        df = pd.DataFrame(r, columns=NAMES)
        for n in NAMES:
            if UNITS[n] == "bool":
                df[n] = df[n].astype(bool)
        df["trial"] = df["trial"].astype(int)
        df["sample"] = df["sample"].astype(int)
        df.attrs = {"summary": tables.summaries.get(k, {}), "units": dict(UNITS), "problems": list(tables.problems)}
        frames[k] = df
    return frames
