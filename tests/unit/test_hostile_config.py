"""Hostile and careless config files: every one is a ConfigError with a short message, never a hang."""

from __future__ import annotations

import dataclasses

import pytest
import yaml
from hypothesis import example, given, settings
from hypothesis import strategies as st

from trms_rt.config import (
    MAX_CONFIG_BYTES,
    MAX_TRIAL_MEMORY_BYTES,
    Config,
    parse_config_text,
    render_yaml,
    trial_memory_bytes,
    validate,
)
from trms_rt.errors import ConfigError, DesignError

BILLION_LAUGHS = b"""
a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]
b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]
c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]
d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]
e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]
f: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]
g: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f]
h: &h [*g,*g,*g,*g,*g,*g,*g,*g,*g]
control: *h
"""


@pytest.mark.parametrize(
    "text, words",
    [
        (BILLION_LAUGHS, "aliases"),
        (
            b"control:\n  actuator:\n    voltage_limit_V: 2.5\n    voltage_limit_V: 24\n",
            "duplicate key 'voltage_limit_V'",
        ),
        (b"control: {gamma1: [1, 2], gamma1: [3, 4]}\n", "duplicate key 'gamma1'"),
        (b"x: " + b"[" * 50_000 + b"]" * 50_000 + b"\n", "nested more than"),
        (b"\xff\xfe\x00c\x00o", "not UTF-8"),
        (b"", "is empty"),
        (b"# nothing but comments\n\n", "is empty"),
        (b"control: [\n", "not valid YAML at line 2"),
        (b"control: {sample_time_s: " + b"9" * 6000 + b"}\n", "cannot be read"),
        (b"x: !!python/object/apply:os.system [true]\n", "not valid YAML"),
        (b"? [1, 2]\n: 3\n", "plain name"),
        (b"- 1\n- 2\n", "top level: expected a mapping"),
        (b"control: " + b"x" * (MAX_CONFIG_BYTES + 1), "at most"),
    ],
)
def test_hostile_config_text_is_refused_with_a_reason(text, words):
    with pytest.raises(ConfigError) as exc:
        parse_config_text(text, "hostile.yaml")
    msg = str(exc.value)
    assert words in msg, msg
    assert len(msg) < 1000  # a message never echoes the file


def test_a_long_bad_value_is_cut_short_in_the_message():
    with pytest.raises(ConfigError) as exc:
        parse_config_text(b"control: {sample_time_s: '" + b"a" * 100_000 + b"'}\n", "t.yaml")
    assert "control.sample_time_s" in str(exc.value) and len(str(exc.value)) < 300


def test_trials_too_big_for_memory_are_refused_before_they_run():
    ok, errors = validate({"trial": {"duration_s": 60.0}})
    assert errors == [] and trial_memory_bytes(ok) < MAX_TRIAL_MEMORY_BYTES
    _, errors = validate({"trial": {"duration_s": 3600.0}, "ilc": {"period_s": 0.01}})
    assert len(errors) == 1 and "GiB per trial" in errors[0] and "ilc.period_s" in errors[0]


def test_the_estimate_grows_with_the_lifted_size():
    base = Config()
    bigger = dataclasses.replace(base, trial=dataclasses.replace(base.trial, duration_s=300.0))
    assert trial_memory_bytes(bigger) > 50 * (trial_memory_bytes(base) - (100 << 20))


KEYS = [
    "control",
    "ilc",
    "trial",
    "bus",
    "plant",
    "log",
    "loop",
    "service",
    "reference",
    "emulator",
    "sample_time_s",
    "gamma1",
    "voltage_limit_V",
    "duration_s",
    "faults",
    "actuator",
    "dbc_file",
    "x",
]
yaml_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**30), 10**30) | st.floats(allow_nan=True) | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(KEYS), inner, max_size=4),
    max_leaves=30,
)


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(st.sampled_from(KEYS), yaml_values, max_size=6))
def test_any_structure_validates_or_is_a_config_error(data):
    text = yaml.safe_dump(data).encode()
    try:
        cfg = parse_config_text(text, "fuzz.yaml")
    except ConfigError as exc:
        assert len(str(exc)) < 20_000
        return
    assert isinstance(cfg, Config)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2048))
def test_any_bytes_parse_or_are_a_config_error(data):
    try:
        parse_config_text(data, "fuzz.yaml")
    except ConfigError:
        pass


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 20_000), st.binary(min_size=1, max_size=8))
def test_the_shipped_config_with_bytes_spliced_in_parses_or_is_a_config_error(at, junk):
    text = render_yaml(Config()).encode()
    at = at % len(text)
    try:
        parse_config_text(text[:at] + junk + text[at:], "fuzz.yaml")
    except ConfigError:
        pass


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"reference": {"amplitude_rad": [1.5, 0.4], "offset_rad": [1.0, 0.0]}}, "yaw reference reaches 2.5 rad"),
        ({"reference": {"offset_rad": [0.0, 1.0]}}, "pitch reference reaches 1.4 rad"),
        ({"trial": {"initial_angles_rad": [0.4, -1.3]}}, "trial.initial_angles_rad[1]: -1.3 rad"),
    ],
)
def test_a_reference_or_start_beyond_the_soft_limits_is_refused_before_a_trial(overrides, words):
    from trms_rt.runtime.trials import make_scenario

    cfg, errors = validate(overrides)
    assert errors == []  # each value alone is in range: only together with the limits is it wrong
    with pytest.raises(ConfigError) as exc:
        make_scenario(cfg)
    assert any(words in p and "limit" in p for p in exc.value.problems), exc.value.problems


def _leaf_paths(mapping: dict, prefix: tuple = ()) -> list[tuple]:
    out: list[tuple] = []
    for key, value in mapping.items():
        if isinstance(value, dict):
            out += _leaf_paths(value, (*prefix, key))
        elif not isinstance(value, list) or all(isinstance(v, (int, float)) for v in value):
            out.append((*prefix, key))
    return out


SHIPPED_MAPPING = yaml.safe_load(render_yaml(Config()))
NUMERIC_LEAVES = [p for p in _leaf_paths(SHIPPED_MAPPING) if p[0] != "faults"]
EXTREMES = [1e308, -1e308, 5e-324, 1e30, -1e30, 2**70, 0, -1, 1e15]


@settings(max_examples=120, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(NUMERIC_LEAVES), st.sampled_from(EXTREMES)), min_size=1, max_size=2))
@example([(("control", "gamma1"), 5e-324)])  # found by CI: the design refuses it, not the schema
def test_extreme_numbers_anywhere_are_refused_or_make_a_scenario_never_an_overflow(changes):
    """A value the schema lets through must also survive the derived physics (inertias, memory, filters)."""
    from trms_rt.runtime.trials import make_scenario

    data = yaml.safe_load(render_yaml(Config()))
    for path, value in changes:
        node = data
        for key in path[:-1]:
            node = node[key]
        old = node[path[-1]]
        node[path[-1]] = [value] * len(old) if isinstance(old, list) else value
    try:
        cfg = parse_config_text(yaml.safe_dump(data).encode(), "extreme.yaml")
        make_scenario(cfg)
    except (ConfigError, DesignError):  # refused by name: the schema, or the design (Γ1 = 5e-324 is not Hurwitz)
        pass


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"plant": {"l_t_m": 1e308}}, "plant.l_t_m"),
        ({"plant": {"m_b_kg": 1e200}}, "plant.m_b_kg"),
        ({"trial": {"duration_s": 1e308}}, "GiB per trial"),
    ],
)
def test_values_whose_physics_would_overflow_are_refused_by_name(overrides, words):
    _, errors = validate(overrides)
    assert any(words in e for e in errors), errors
