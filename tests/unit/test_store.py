"""The feedforward store: atomic, checksummed, resumed only for the config it was learned with."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from trms_rt.config import Config
from trms_rt.store import config_fingerprint, load_feedforward, save_feedforward


@pytest.fixture
def mu():
    return np.random.default_rng(1).normal(size=(300, 2))


def test_round_trip(tmp_path, mu):
    p = tmp_path / "state" / "ff.json"
    fp = config_fingerprint(Config())
    save_feedforward(p, mu, fp, 7)
    got, msg, n = load_feedforward(p, fp, (300, 2))
    assert np.array_equal(got, mu) and n == 7 and "learned from 7 trial(s)" in msg
    assert [f.name for f in p.parent.iterdir()] == ["ff.json"]  # no temporary file left behind


def test_corruption_fails_the_checksum(tmp_path, mu):
    p = tmp_path / "ff.json"
    fp = config_fingerprint(Config())
    save_feedforward(p, mu, fp, 1)
    body = json.loads(p.read_text())
    body["mu"][5][0] += 0.001
    p.write_text(json.dumps(body))
    got, msg, n = load_feedforward(p, fp, (300, 2))
    assert got is None and n == 0 and "checksum" in msg


def test_truncated_file_is_ignored_with_a_reason(tmp_path, mu):
    p = tmp_path / "ff.json"
    fp = config_fingerprint(Config())
    save_feedforward(p, mu, fp, 1)
    p.write_text(p.read_text()[:100])
    got, msg, _ = load_feedforward(p, fp, (300, 2))
    assert got is None and "unreadable" in msg


def test_a_different_config_is_not_resumed(tmp_path, mu):
    p = tmp_path / "ff.json"
    cfg = Config()
    save_feedforward(p, mu, config_fingerprint(cfg), 3)
    other = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, gamma1=(3.0, 4.0)))
    got, msg, _ = load_feedforward(p, config_fingerprint(other), (300, 2))
    assert got is None and "different config" in msg
    # the bus or the log settings do not change what μ means
    same = dataclasses.replace(cfg, log=dataclasses.replace(cfg.log, flush_period_s=0.5))
    assert config_fingerprint(same) == config_fingerprint(cfg)


def test_missing_file_and_wrong_shape(tmp_path, mu):
    fp = config_fingerprint(Config())
    got, msg, _ = load_feedforward(tmp_path / "none.json", fp, (300, 2))
    assert got is None and "no saved feedforward" in msg
    save_feedforward(tmp_path / "ff.json", mu, fp, 1)
    got, msg, _ = load_feedforward(tmp_path / "ff.json", fp, (200, 2))
    assert got is None and "shape" in msg


def test_a_failed_write_leaves_the_old_file(tmp_path, mu, monkeypatch):
    p = tmp_path / "ff.json"
    fp = config_fingerprint(Config())
    save_feedforward(p, mu, fp, 1)
    import trms_rt.store as store

    def boom(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store.os, "replace", boom)
    with pytest.raises(OSError):
        save_feedforward(p, mu * 2, fp, 2)
    got, _, n = load_feedforward(p, fp, (300, 2))
    assert np.array_equal(got, mu) and n == 1
