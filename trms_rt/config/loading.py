"""Reading config files: a hardened YAML loader, one file or layers of files, and their problems."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from trms_rt.config.schema import BusConfig, Config, ReferenceConfig
from trms_rt.config.schema import short as _short
from trms_rt.config.validate import validate
from trms_rt.errors import ConfigError

MAX_CONFIG_BYTES = 1 << 20  # the shipped config is ~25 kB
MAX_YAML_DEPTH = 12  # the schema nests 4 deep


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that refuses what a config never needs and an attacker uses.

    Aliases (``*name``: the "billion laughs" expansion), duplicate keys (the later one
    would silently win) and nesting deeper than :data:`MAX_YAML_DEPTH` are errors.
    """

    _depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            raise ConfigError(
                f"line {mark.line + 1}: YAML aliases (*{self.peek_event().anchor}) are not "
                "allowed in a config; write the value out"
            )
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                mark = self.peek_event().start_mark
                raise ConfigError(
                    f"line {mark.line + 1}: nested more than {MAX_YAML_DEPTH} levels deep; "
                    "a config nests at most 4 (see `trms-rt show-config`)"
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                hash(key)
            except TypeError:
                raise ConfigError(
                    f"line {key_node.start_mark.line + 1}: a mapping key must be a plain name, not {type(key).__name__}"
                ) from None
            if key in seen:
                raise ConfigError(
                    f"line {key_node.start_mark.line + 1}: duplicate key {_short(key)} (first on "
                    f"line {seen[key] + 1}); YAML would silently keep only the last: remove one"
                )
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


def parse_yaml_mapping(text: bytes | str, source: str = "<text>") -> Any:
    """Config YAML parsed by the hardened loader (pure); not yet validated.

    Raises
    ------
    ConfigError
        Too large, not UTF-8, not YAML, empty, aliases, duplicate keys or too deep.
    """
    if len(text) > MAX_CONFIG_BYTES:
        raise ConfigError(
            f"config {source!r} is {len(text)} bytes; a config is at most {MAX_CONFIG_BYTES >> 10} kB "
            "(the shipped one is ~25 kB): is this the right file?"
        )
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(f"config {source!r} is not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    try:
        data = yaml.load(text, Loader=_StrictLoader)
    except ConfigError as exc:
        raise ConfigError(f"config {source!r}: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        what = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"config {source!r} is not valid YAML{where}: {str(what)[:200]}") from None
    except RecursionError:
        raise ConfigError(f"config {source!r} is nested too deeply to be a config") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ConfigError(f"config {source!r}: a value cannot be read: {str(exc)[:120]}") from None
    if data is None:
        raise ConfigError(
            f"config {source!r} is empty; start from `trms-rt show-config > FILE` (every key with its default)"
        )
    return data


def _raise_problems(source: str, errors: list[str]) -> None:
    if errors:
        shown = errors[:50] + ([f"... and {len(errors) - 50} more"] if len(errors) > 50 else [])
        raise ConfigError(f"{source}: {len(errors)} problem(s):\n  " + "\n  ".join(shown))


def parse_config_text(text: bytes | str, source: str = "<text>") -> Config:
    """Parse and validate config YAML (pure: no file access, relative paths left as written).

    Raises
    ------
    ConfigError
        Too large, not UTF-8, not YAML, empty, aliases, duplicate keys, too deep, or any
        invalid value; the message lists every problem with its key, value and the fix.
    """
    cfg, errors = validate(parse_yaml_mapping(text, source), source=source)
    _raise_problems(source, errors)
    return cfg


ConfigPaths = str | Path | Sequence[str | Path]


def load_config(paths: ConfigPaths) -> Config:
    """Load and validate a config file, or layers of them (later files win); relative file paths are made
    relative to the file that names them.

    Each layer is checked on its own (every key known, every value valid) and the merged config as a
    whole (cross-checks): a layer is a partial config, an overlay of a few keys over ``trms.yaml``.

    Raises
    ------
    ConfigError
        Missing or unreadable file, and everything :func:`parse_config_text` refuses, naming the file.
    """
    merged, source = load_config_mapping(paths)
    cfg, errors = validate(merged, source=source)
    _raise_problems(source, errors)
    return cfg


def load_config_mapping(paths: ConfigPaths) -> tuple[dict[str, Any], str]:
    """The layers merged into one mapping (each validated alone), and the source name ``a + b``.

    Relative ``bus.dbc_file`` and ``reference.csv_file`` are made absolute against the layer that
    names them; one that no layer names (the default) against the first layer's directory.
    """
    layers = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    if not layers:
        raise ConfigError("no config given; pass one with -c (and overlays with more -c)")
    merged: dict[str, Any] = {}
    for p in layers:
        data = parse_yaml_mapping(_read_file(p), str(p))
        _, errors = validate(data, source=str(p), cross_checks=False)
        _raise_problems(str(p), errors)
        merged = _merge(merged, _anchored(data, p.parent))
    _anchored_defaults(merged, layers[0].parent)
    return merged, " + ".join(str(p) for p in layers)


def _read_file(p: Path) -> bytes:
    try:
        if p.exists() and not p.is_file():  # a directory, a FIFO (reading it would block), a device
            raise ConfigError(f"config {str(p)!r} is not a regular file; pass a YAML file with -c")
        with open(p, "rb") as fh:
            return fh.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(
            f"config file {str(p)!r} not found; pass an existing file with -c "
            "(without -c the shipped one is used; `trms-rt init DIR` writes an editable copy to DIR)"
        ) from None
    except OSError as exc:
        raise ConfigError(f"config file {str(p)!r} cannot be read: {exc.strerror}") from None


_FILE_KEYS = (("bus", "dbc_file"), ("reference", "csv_file"), ("plant", "fmu", "file"))


def _anchored(data: dict[str, Any], base: Path) -> dict[str, Any]:
    """``data`` with its relative file paths made absolute against ``base`` (a copy; pure)."""
    out = dict(data)
    for *sections, key in _FILE_KEYS:
        out = _anchor_at(out, sections, key, base)
    return out


def _anchor_at(node: dict[str, Any], sections: list[str], key: str, base: Path) -> dict[str, Any]:
    if sections:
        child = node.get(sections[0])
        if not isinstance(child, dict):
            return node
        return {**node, sections[0]: _anchor_at(child, sections[1:], key, base)}
    value = node.get(key)
    if isinstance(value, str) and value and not Path(value).is_absolute():
        return {**node, key: str(base / value)}
    return node


def _anchored_defaults(merged: dict[str, Any], base: Path) -> None:
    """A file key no layer named takes its default, relative to the first layer (the FMU's is empty)."""
    defaults = {"bus": BusConfig().dbc_file, "reference": ReferenceConfig().csv_file}
    for section, key in _FILE_KEYS[:2]:
        node = merged.setdefault(section, {})
        if (
            isinstance(node, dict)
            and key not in node
            and defaults[section]
            and not Path(defaults[section]).is_absolute()
        ):
            node[key] = str(base / defaults[section])


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on ``base``: sections merge key by key, any other value (lists included) is replaced."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def config_errors(paths: ConfigPaths) -> list[str]:
    """Return every problem of a config file (or layers of them) as a list of messages (empty when valid)."""
    try:
        load_config(paths)
    except ConfigError as exc:
        lines = str(exc).splitlines()
        return [line.strip() for line in lines[1:]] or [lines[0]]
    return []
