"""Validation: a parsed mapping to a :class:`~trms_rt.config.schema.Config` and every problem found.

Unknown keys, wrong types, NaN, out-of-range values and bad choices are collected, not raised
one at a time; cross-checks between sections (memory, the trial's shape, the settle plan) run
once the values themselves are valid.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
from typing import Any, get_args, get_origin, get_type_hints

from trms_rt.config.schema import Config
from trms_rt.config.schema import describe as _describe
from trms_rt.config.schema import short as _short

_FLOAT_TEXT = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+$")


def _check_number(key: str, value: Any, meta: dict[str, Any], kind: type, errors: list[str]) -> Any:
    if isinstance(value, str) and _FLOAT_TEXT.match(value.strip()):
        value = float(value)  # PyYAML (YAML 1.1) reads 1e-4 as a string; users mean the number
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        errors.append(f"{key}: {_short(value)} is not a number; expected {_describe(meta, kind.__name__)}")
        return None
    if kind is int and not float(value).is_integer():
        errors.append(f"{key}: {_short(value)} is not a whole number; expected {_describe(meta, 'int')}")
        return None
    if not math.isfinite(value):
        errors.append(f"{key}: {_short(value)} is not finite; expected {_describe(meta, kind.__name__)}")
        return None
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)) or hi is not None and value > hi:
        errors.append(f"{key}: {_short(value)} is out of range; expected {_describe(meta, kind.__name__)}")
    return kind(value)


_INVALID = object()  # a value that failed its check (the error is already in ``errors``)


def _build(cls: type, data: Any, prefix: str, errors: list[str]) -> Any:
    """``cls`` built from the mapping ``data`` at ``prefix``; every problem appended to ``errors``."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        errors.append(f"{prefix.rstrip('.') or 'top level'}: expected a mapping of keys, got {type(data).__name__}")
        return cls()
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "source"}
    for key in data:
        if key not in fields:
            near = ", ".join(sorted(fields))
            errors.append(
                f"{prefix}{_short(key, 40) if not isinstance(key, str) else key[:60]}: unknown key; valid keys here: {near}"
            )
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name in data:
            value = _field_value(hints[name], data[name], prefix + name, dict(f.metadata), errors)
            if value is not _INVALID:
                kwargs[name] = value
    return cls(**kwargs)


def _field_value(kind: Any, value: Any, key: str, meta: dict, errors: list[str]) -> Any:
    """One key's checked value, or :data:`_INVALID` (the problem appended to ``errors``)."""
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):
        return _build(kind, value, key + ".", errors)
    if get_origin(kind) is tuple:
        return _tuple_value(kind, value, key, meta, errors)
    if kind is dict:
        if isinstance(value, dict) and all(
            isinstance(k, str) and isinstance(v, (str, int, float, bool)) for k, v in value.items()
        ):
            return dict(value)
        errors.append(f"{key}: {_short(value)} must be a mapping of names to plain values")
        return _INVALID
    if kind is bool:
        if isinstance(value, bool):
            return value
        errors.append(f"{key}: {_short(value)} is not true/false")
        return _INVALID
    if kind is str:
        return _str_value(value, key, meta, errors)
    if kind in (int, float):
        checked = _check_number(key, value, meta, kind, errors)
        return _INVALID if checked is None else checked
    raise TypeError(f"unsupported config type {kind} for {key}")  # pragma: no cover - a schema bug


def _tuple_value(kind: Any, value: Any, key: str, meta: dict, errors: list[str]) -> Any:
    """A tuple of mappings (``tuple[Section, ...]``) or of a fixed number of numbers."""
    item_cls = get_args(kind)[0]
    if dataclasses.is_dataclass(item_cls):
        if not isinstance(value, list):
            errors.append(f"{key}: expected a list of mappings, got {_short(value)}")
            return _INVALID
        return tuple(_build(item_cls, v, f"{key}[{i}].", errors) for i, v in enumerate(value))  # type: ignore[arg-type]
    n = len(get_args(kind))
    if not isinstance(value, (list, tuple)) or len(value) != n:
        errors.append(f"{key}: {_short(value)} must be a list of {n} numbers; expected each {_describe(meta, 'float')}")
        return _INVALID
    items = [_check_number(f"{key}[{i}]", v, meta, float, errors) for i, v in enumerate(value)]
    return tuple(items) if all(v is not None for v in items) else _INVALID


def _str_value(value: Any, key: str, meta: dict, errors: list[str]) -> Any:
    if not isinstance(value, str):
        errors.append(f"{key}: {_short(value)} is not a string; expected {_describe(meta, 'string')}")
        return _INVALID
    if meta.get("choices") and value not in meta["choices"]:
        errors.append(f"{key}: {_short(value)} is not allowed; expected {_describe(meta, 'string')}")
        return _INVALID
    return value


MAX_TRIAL_MEMORY_BYTES = 4 << 30
_BYTES_PER_INNER_SAMPLE = 2000  # trial record, noise, references, log queue (measured: 1.6 kB)
_BYTES_PER_LIFTED_ENTRY = 64  # the norm-optimal design holds ~7 n_outer² float64 matrices (measured: 58 B)
_BASE_BYTES = 100 << 20


def trial_memory_bytes(cfg: Config) -> int:
    """Memory a trial of this config needs, estimated from its sizes (bytes).

    ``n_inner = trial.duration_s / control.sample_time_s`` samples cost ~2 kB each and the
    lifted ILC matrices grow with ``n_outer² = (trial.duration_s / ilc.period_s)²``.
    """
    n_inner = cfg.trial.duration_s / cfg.control.sample_time_s
    n_outer = cfg.trial.duration_s / cfg.ilc.period_s
    need = _BASE_BYTES + _BYTES_PER_INNER_SAMPLE * n_inner + _BYTES_PER_LIFTED_ENTRY * n_outer**2
    return int(need) if math.isfinite(need) else sys.maxsize  # a duration near the float limit


def _cross_checks(cfg: Config, errors: list[str]) -> None:
    ts = cfg.control.sample_time_s
    ratio = cfg.ilc.period_s / ts
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        errors.append(
            f"ilc.period_s: {cfg.ilc.period_s!r} must be a whole multiple of "
            f"control.sample_time_s ({ts!r}); e.g. {ts * max(1, round(ratio)):g}"
        )
    need = trial_memory_bytes(cfg)
    if need > MAX_TRIAL_MEMORY_BYTES:
        n_outer = cfg.trial.duration_s / cfg.ilc.period_s
        errors.append(
            f"trial.duration_s: {cfg.trial.duration_s:g} s with ilc.period_s {cfg.ilc.period_s:g} s "
            f"({n_outer:.0f} learning samples) and control.sample_time_s {ts:g} s needs about "
            f"{need / (1 << 30):.1f} GiB per trial, more than the {MAX_TRIAL_MEMORY_BYTES >> 30} GiB "
            f"allowed; shorten the trial or lengthen ilc.period_s"
        )
        return  # the checks below would only repeat the sizes
    steps = cfg.trial.duration_s / cfg.ilc.period_s
    if abs(steps - round(steps)) > 1e-6:
        errors.append(
            f"trial.duration_s: {cfg.trial.duration_s!r} must be a whole multiple of "
            f"ilc.period_s ({cfg.ilc.period_s!r})"
        )
    sub = cfg.plant.integration_rate_hz * ts
    if abs(sub - round(sub)) > 1e-6:
        errors.append(
            f"plant.integration_rate_hz: {cfg.plant.integration_rate_hz!r} times "
            f"control.sample_time_s must be a whole number of substeps"
        )
    for key in ("actuation_delay_s", "measurement_delay_s"):
        delay = getattr(cfg.plant.sensing, key)
        if delay > 5 * ts + 1e-12:  # the rig keeps a few periods of history, not a trial's
            errors.append(
                f"plant.sensing.{key}: {delay!r} s is more than 5 control periods "
                f"(control.sample_time_s {ts!r}); give at most {5 * ts:g} s"
            )
    if (cfg.plant.actuator == "ideal_torque") != (cfg.control.actuator.output == "torque"):
        errors.append(
            f"control.actuator.output: {cfg.control.actuator.output!r} does not fit "
            f"plant.actuator {cfg.plant.actuator!r}; use output torque with ideal_torque "
            f"and output voltage with rotor"
        )
    _check_bus(cfg, errors)
    _check_reference(cfg, errors)
    _check_settle_plan(cfg, errors)
    for i, b in enumerate(cfg.trial.step_bounds):
        if b.t_s >= cfg.trial.duration_s:
            errors.append(
                f"trial.step_bounds[{i}].t_s: {b.t_s!r} is not inside the trial (duration {cfg.trial.duration_s!r} s)"
            )


def _check_bus(cfg: Config, errors: list[str]) -> None:
    """The E2E window and the frame ages against each other and the receive timeout."""
    if cfg.bus.e2e_max_errors >= cfg.bus.e2e_window_cycles:
        errors.append(
            f"bus.e2e_max_errors: {cfg.bus.e2e_max_errors!r} must be less than bus.e2e_window_cycles "
            f"({cfg.bus.e2e_window_cycles!r}), or a kind could never become invalid"
        )
    if cfg.bus.e2e_min_ok > cfg.bus.e2e_window_cycles:
        errors.append(
            f"bus.e2e_min_ok: {cfg.bus.e2e_min_ok!r} must not exceed bus.e2e_window_cycles "
            f"({cfg.bus.e2e_window_cycles!r}), or a kind could never become valid"
        )
    for i, age in enumerate(cfg.bus.frame_age_limit_s):
        if age > cfg.bus.receive_timeout_s:
            errors.append(
                f"bus.frame_age_limit_s[{i}]: {age!r} is longer than bus.receive_timeout_s "
                f"({cfg.bus.receive_timeout_s!r}), so it never applies; lower it or raise the timeout"
            )


def _check_reference(cfg: Config, errors: list[str]) -> None:
    """The speed profile's fractions, and a CSV reference's file."""
    for a, (up, down) in enumerate(
        zip(cfg.reference.transition_accel_fraction, cfg.reference.transition_decel_fraction)
    ):
        if (up > 0) != (down > 0) or up + down > 1.0:
            errors.append(
                f"reference.transition_accel_fraction[{a}] {up!r} and transition_decel_fraction[{a}] {down!r}: "
                "give both 0 (the quintic) or both > 0 with a sum of at most 1 (the speed rises, holds, falls)"
            )
    if cfg.reference.kind == "csv" and not cfg.reference.csv_file:
        errors.append("reference.csv_file: empty; kind csv needs a file with columns t_s,yaw_rad,pitch_rad")
    if cfg.plant.fmu.file and cfg.plant.actuator == "ideal_torque":
        errors.append(
            f"plant.fmu.file {cfg.plant.fmu.file!r} with plant.actuator 'ideal_torque': an FMU rig takes the motor "
            "voltages; use plant.actuator 'rotor' (the default)"
        )


def _check_settle_plan(cfg: Config, errors: list[str]) -> None:
    sp = cfg.settle_plan
    if sp.after_trial == 0:
        return
    pieces = sp.piece_s / cfg.ilc.period_s
    if abs(pieces - round(pieces)) > 1e-6 or round(pieces) < 1:
        errors.append(
            f"settle_plan.piece_s: {sp.piece_s!r} must be a whole multiple of ilc.period_s "
            f"({cfg.ilc.period_s!r}); e.g. {cfg.ilc.period_s * max(1, round(pieces)):g}"
        )
    if not any(b.axis == "yaw" and b.t_s > 0 for b in cfg.trial.step_bounds):
        errors.append(
            f"settle_plan.after_trial: {sp.after_trial!r} plans the yaw steps of trial.step_bounds, "
            "which has no yaw step after t = 0; add one (e.g. {t_s: 15.0, axis: yaw, bound_s: 2.2}) "
            "or set settle_plan.after_trial 0"
        )


def validate(data: Any, source: str = "<mapping>", cross_checks: bool = True) -> tuple[Config, list[str]]:
    """Build a :class:`Config` from a parsed YAML mapping and return it with every problem found.

    Parameters
    ----------
    data : mapping
        Parsed YAML (``None`` means all defaults).
    source : str
        Where the data came from, kept in ``Config.source`` and used in messages.
    cross_checks : bool
        Also check the sections against each other (False for one layer of several: a partial config).

    Returns
    -------
    (Config, list of str)
        The config (defaults where a value was bad) and one message per problem.
    """
    errors: list[str] = []
    cfg = _build(Config, data, "", errors)
    cfg = dataclasses.replace(cfg, source=source)
    if not errors and cross_checks:
        _cross_checks(cfg, errors)
    return cfg, errors
