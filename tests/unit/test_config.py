"""Config loading: every bad value is a ConfigError that names its key."""

import dataclasses
import math
import re

import pytest
import yaml

from trms_rt.config import Config, as_mapping, config_errors, load_config, render_yaml, validate, with_settings
from trms_rt.errors import ConfigError, TrmsError


def _leaves(obj, prefix=""):
    """(dotted key, field, value) of every scalar or pair field of a config dataclass."""
    for f in dataclasses.fields(obj):
        if f.name == "source":
            continue
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            yield from _leaves(v, prefix + f.name + ".")
        elif not (isinstance(v, tuple) and v and dataclasses.is_dataclass(v[0])):
            yield prefix + f.name, f, v


LEAVES = list(_leaves(Config()))


def _set(data: dict, dotted: str, value):
    keys = dotted.split(".")
    for k in keys[:-1]:
        data = data.setdefault(k, {})
    data[keys[-1]] = value


def _bad_values(field, value):
    meta = field.metadata
    if meta.get("choices"):
        return ["no-such-choice", 3]
    if isinstance(value, bool):
        return ["yes please", 1.5]
    if isinstance(value, str):
        return [42]
    bad = ["text", float("nan")]
    if meta.get("lo") is not None:
        bad.append(meta["lo"] - 1.0)
    if meta.get("hi") is not None:
        bad.append(meta["hi"] * 2 + 1.0)
    if isinstance(value, tuple):
        bad = [[b, b] for b in bad] + [[1.0]]
    return bad


CASES = [(key, bad) for key, f, v in LEAVES for bad in _bad_values(f, v)]


def test_defaults_are_valid():
    cfg, errors = validate({})
    assert errors == []
    assert cfg == Config(source=cfg.source)


def test_shipped_config_loads(shipped_config_path):
    cfg = load_config(shipped_config_path)
    assert cfg.control.sample_time_s == 0.01
    assert cfg.reference.amplitude_rad == (0.4, 0.4)


def test_shipped_config_lists_every_key(shipped_config_path):
    text = shipped_config_path.read_text()
    for key, _, _ in LEAVES:
        assert f"{key.split('.')[-1]}:" in text, f"config/trms.yaml does not document {key}"


@pytest.mark.parametrize("key,bad", CASES, ids=[f"{k}={b!r}" for k, b in CASES])
def test_every_bad_value_names_its_key(key, bad):
    data: dict = {}
    _set(data, key, bad)
    _, errors = validate(data)
    assert errors, f"{key}={bad!r} was accepted"
    assert any(e.startswith(key) for e in errors), errors


def test_unknown_key_lists_valid_keys():
    _, errors = validate({"control": {"gamma3": [1, 1]}})
    assert len(errors) == 1
    assert errors[0].startswith("control.gamma3: unknown key")
    assert "gamma1" in errors[0] and "gamma2" in errors[0]


def test_all_problems_reported_at_once(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(
        yaml.safe_dump(
            {"control": {"sample_time_s": -1, "gamma1": [1, math.nan]}, "ilc": {"law": "magic"}, "trial": {"nope": 1}}
        )
    )
    problems = config_errors(p)
    keys = {e.split(":")[0] for e in problems}
    assert keys == {"control.sample_time_s", "control.gamma1[1]", "ilc.law", "trial.nope"}
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, TrmsError)
    assert "4 problem(s)" in str(exc.value)


def test_cross_check_outer_period_multiple_of_ts():
    _, errors = validate({"ilc": {"period_s": 0.015}})
    assert errors and errors[0].startswith("ilc.period_s") and "whole multiple" in errors[0]


def test_cross_check_actuator_output_matches_plant():
    _, errors = validate({"plant": {"actuator": "ideal_torque"}})
    assert errors and errors[0].startswith("control.actuator.output")


def test_cross_check_frame_age_limit_inside_the_receive_window():
    _, errors = validate({"bus": {"receive_timeout_s": 0.004, "frame_age_limit_s": [0.003, 0.005]}})
    assert errors == [
        "bus.frame_age_limit_s[1]: 0.005 is longer than bus.receive_timeout_s (0.004), "
        "so it never applies; lower it or raise the timeout"
    ]


def test_missing_file_names_the_fix(tmp_path):
    with pytest.raises(ConfigError, match="not found; pass an existing file with -c"):
        load_config(tmp_path / "nope.yaml")


def test_yaml_syntax_error(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("control: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(p)


def test_exponent_without_dot_is_a_number():
    cfg, errors = validate(yaml.safe_load("ilc: {change_weight: [1e-4, 2E-3]}"))
    assert errors == []
    assert cfg.ilc.change_weight == (1e-4, 2e-3)


def test_render_round_trips():
    cfg, _ = validate({"control": {"gamma1": [1.5, 3.0]}, "ilc": {"change_weight": [1e-5, 2e-2]}})
    again, errors = validate(yaml.safe_load(render_yaml(cfg)))
    assert errors == []
    assert dataclasses.replace(again, source="") == dataclasses.replace(cfg, source="")


def test_as_mapping_round_trips_through_validate(shipped_config_path):
    cfg = load_config(shipped_config_path)
    back, errors = validate(as_mapping(cfg), cfg.source)
    assert errors == [] and back == cfg


def test_with_settings_changes_only_the_named_keys_and_validates_them(shipped_config_path):
    cfg = load_config(shipped_config_path)
    new = with_settings(cfg, {"ilc.change_weight": [0.002, 0.0003], "loop.pause_s": 2})
    assert new.ilc.change_weight == (0.002, 0.0003) and new.loop.pause_s == 2.0
    assert dataclasses.replace(new, ilc=cfg.ilc, loop=cfg.loop) == cfg
    for changes, words in (
        ({"ilc.change_weight": [-1, 2]}, "ilc.change_weight[0]: -1 is out of range"),
        ({"ilc.change_weight": "x" * 10_000}, "must be a list of 2 numbers"),
        ({"ilc.nope": 1}, "'ilc.nope': no such setting"),
        ({"ilc": {}}, "'ilc': no such setting"),
        ({"a.b.c.d": 1}, "no such setting"),
    ):
        with pytest.raises(ConfigError, match=re.escape(words)) as info:
            with_settings(cfg, changes)
        assert len(str(info.value)) < 400


# --------------------------------------------------------------------------- layered configs


def test_an_overlay_changes_only_its_keys_and_the_later_file_wins(tmp_path, shipped_config_path):
    from trms_rt.config import load_config

    one = tmp_path / "one.yaml"
    one.write_text("trial:\n  duration_s: 10.0\n  step_bounds: []\nilc:\n  reject_margin: 0.2\n")
    two = tmp_path / "two.yaml"
    two.write_text("ilc:\n  reject_margin: 0.3\n")
    cfg = load_config([shipped_config_path, one, two])
    base = load_config(shipped_config_path)
    assert cfg.trial.duration_s == 10.0 and cfg.trial.step_bounds == () and cfg.ilc.reject_margin == 0.3
    assert cfg.ilc.learn_after_s == base.ilc.learn_after_s and cfg.control == base.control
    assert cfg.source == f"{shipped_config_path} + {one} + {two}"


def test_every_layer_is_checked_and_named_and_the_whole_is_cross_checked(tmp_path, shipped_config_path):
    from trms_rt.config import load_config

    bad = tmp_path / "bad.yaml"
    bad.write_text("trial:\n  durationx: 3\n")
    with pytest.raises(ConfigError, match=r"(?s)bad\.yaml: 1 problem.*trial\.durationx: unknown key"):
        load_config([shipped_config_path, bad])
    short = tmp_path / "short.yaml"  # valid alone as values; the default step bounds reach past 10 s
    short.write_text("trial:\n  duration_s: 10.0\n")
    with pytest.raises(ConfigError, match=r"\+ .*short\.yaml"):
        load_config([shipped_config_path, short])


def test_a_layers_file_paths_are_relative_to_that_layer(tmp_path, shipped_config_path):
    from trms_rt.config import load_config

    sub = tmp_path / "rig"
    sub.mkdir()
    (sub / "mine.dbc").write_text("")
    over = sub / "rig.yaml"
    over.write_text("bus:\n  dbc_file: mine.dbc\n")
    assert load_config([shipped_config_path, over]).bus.dbc_file == str(sub / "mine.dbc")
    assert load_config(shipped_config_path).bus.dbc_file == str(shipped_config_path.parent / "trms.dbc")


@pytest.mark.parametrize("name", ["paper_p_type", "trms_two_dof", "trms_two_dof_two_period", "trms_two_period"])
def test_every_shipped_variant_is_a_short_overlay_of_trms_yaml(name, shipped_config_path):
    from trms_rt.config import as_mapping, load_config

    variant = shipped_config_path.parent / f"{name}.yaml"
    assert len(variant.read_text().splitlines()) <= 60
    alone, layered = load_config(variant), load_config([shipped_config_path, variant])
    assert as_mapping(alone) == as_mapping(layered)
    assert as_mapping(alone) != as_mapping(load_config(shipped_config_path))


def test_the_cli_takes_layers_and_shows_the_effective_config(tmp_path, shipped_config_path):
    import io

    from trms_rt.cli import main

    over = tmp_path / "short.yaml"
    over.write_text("trial:\n  duration_s: 2.0\n  step_bounds: []\n")
    out, err = io.StringIO(), io.StringIO()
    assert main(["show-config", "-c", str(shipped_config_path), "-c", str(over)], out, err) == 0, err.getvalue()
    assert "  duration_s: 2  #" in out.getvalue()
    out, err = io.StringIO(), io.StringIO()
    assert main(["simulate", "-c", str(shipped_config_path), "-c", str(over), "-n", "1", "--json"], out, err) == 0
    assert len(out.getvalue().splitlines()) == 1
    out, err = io.StringIO(), io.StringIO()
    assert main(["check-config", str(shipped_config_path), str(over)], out, err) == 0 and "+" in out.getvalue()
