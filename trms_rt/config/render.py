"""A config as data and as text: the mapping it parses from, flat settings changed, the commented template."""

from __future__ import annotations

import dataclasses
from typing import Any, get_args, get_type_hints

from trms_rt.config.schema import Config
from trms_rt.config.schema import describe as _describe
from trms_rt.config.schema import short as _short
from trms_rt.config.validate import validate
from trms_rt.errors import ConfigError


def as_mapping(cfg: Config) -> dict[str, Any]:
    """``cfg`` as the nested mapping its YAML file parses to: ``validate(as_mapping(cfg))`` gives it back."""

    def plain(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    data = plain(dataclasses.asdict(cfg))
    data.pop("source", None)
    return data


def with_settings(cfg: Config, changes: dict[str, Any]) -> Config:
    """``cfg`` with flat ``section.key`` settings changed, validated as a config file would be.

    Raises
    ------
    ConfigError
        A key that is not a setting, or a value the schema refuses (every problem named).
    """
    data = as_mapping(cfg)
    for key, value in changes.items():
        node: Any = data
        parts = str(key).split(".")
        for part in parts[:-1]:
            node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict) or parts[-1] not in node or isinstance(node[parts[-1]], dict):
            raise ConfigError(f"{_short(key)}: no such setting (see trms-rt show-config)")
        node[parts[-1]] = value
    new, errors = validate(data, cfg.source)
    if errors:
        raise ConfigError("; ".join(errors))
    return new


# --------------------------------------------------------------------------- rendering


def _yaml_scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        t = f"{v:.6g}"
        mant = t.split("e")[0]
        return t.replace("e", ".0e") if "e" in t and "." not in mant else t  # YAML 1.1 needs a dot
    if isinstance(v, str):
        return json_str(v)
    return str(v)


def json_str(s: str) -> str:
    """A YAML-safe double-quoted string."""
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _render(obj: Any, default: Any, indent: int, lines: list[str]) -> None:
    pad = "  " * indent
    for f in dataclasses.fields(obj):
        if f.name == "source":
            continue
        v, dv = getattr(obj, f.name), getattr(default, f.name)
        if dataclasses.is_dataclass(v):
            doc = (type(v).__doc__ or "").strip().splitlines()[0]
            lines.append(f"{pad}{f.name}:  # {doc}")
            _render(v, dv, indent + 1, lines)
            continue
        if isinstance(v, dict):
            inner = ", ".join(f"{k}: {_yaml_scalar(x)}" for k, x in v.items())
            lines.append(f"{pad}{f.name}: {{{inner}}}  # {f.metadata.get('unit', '')}")
            continue
        if isinstance(v, tuple) and (not v or dataclasses.is_dataclass(v[0])) and f.metadata.get("unit") is None:
            item_cls = get_args(get_type_hints(type(obj))[f.name])[0]
            doc = (item_cls.__doc__ or "").strip().splitlines()[0]
            keys = ", ".join(g.name for g in dataclasses.fields(item_cls))
            lines.append(f"{pad}{f.name}:{'' if v else ' []'}  # {doc} Each entry has: {keys}")
            for item in v:
                inner = ", ".join(f"{g.name}: {_yaml_scalar(getattr(item, g.name))}" for g in dataclasses.fields(item))
                lines.append(f"{pad}  - {{{inner}}}")
            continue
        meta = f.metadata
        kind = "bool" if isinstance(v, bool) else type(v[0] if isinstance(v, tuple) else v).__name__
        text = "[" + ", ".join(_yaml_scalar(x) for x in v) + "]" if isinstance(v, tuple) else _yaml_scalar(v)
        dtext = "[" + ", ".join(_yaml_scalar(x) for x in dv) + "]" if isinstance(dv, tuple) else _yaml_scalar(dv)
        lines.append(f"{pad}{f.name}: {text}  # {_describe(dict(meta), kind)}; default {dtext}")


def render_yaml(cfg: Config | None = None, header: str = "") -> str:
    """The config as commented YAML: every key with its unit, allowed values and default."""
    cfg = cfg or Config()
    lines = [header] if header else []
    _render(cfg, Config(), 0, lines)
    return "\n".join(lines) + "\n"
