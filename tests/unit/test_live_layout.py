"""The shipped Foxglove layout is what the generator builds, and plots only paths the log has."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from trms_rt.logs.recorder import SCHEMAS

pytest.importorskip("foxglove.layouts", reason="foxglove-sdk is not installed (pip install 'trms-rt[live]')")
SHIPPED = Path(__file__).resolve().parents[2] / "foxglove" / "trms.json"


def schema_has(topic: str, path: list[str]) -> bool:
    node = SCHEMAS[topic]
    for key in path:
        props = node.get("properties", {})
        if key not in props:
            return False
        node = props[key]
    return True


def test_the_shipped_layout_is_the_generated_one():
    from trms_rt.logs.live_layout import layout_json

    assert json.loads(SHIPPED.read_text()) == json.loads(layout_json())


def test_every_path_in_the_layout_exists_in_the_log_schemas():
    text = SHIPPED.read_text()
    paths = set(re.findall(r'"(/trms/[a-z_]+(?:\.[a-z_]+)*)"', text))
    assert len(paths) > 15
    for p in paths:
        topic, *rest = p.split(".")
        assert topic in SCHEMAS, p
        assert not rest or schema_has(topic, rest), f"{p} is not in the {topic} schema"
