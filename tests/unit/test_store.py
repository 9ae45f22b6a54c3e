"""The feedforward store: atomic, checksummed, resumed only for the config it was learned with."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from trms_rt.config import Config
from trms_rt.service.store import config_fingerprint, load_feedforward, save_feedforward


@pytest.fixture
def mu():
    return np.random.default_rng(1).normal(size=(300, 2))


def test_round_trip(tmp_path, mu):
    p = tmp_path / "state" / "ff.json"
    fp = config_fingerprint(Config())
    save_feedforward(p, mu, fp, 7)
    got, msg, n, _problem = load_feedforward(p, fp, (300, 2))
    assert np.array_equal(got, mu) and n == 7 and "learned from 7 trial(s)" in msg
    assert [f.name for f in p.parent.iterdir()] == ["ff.json"]  # no temporary file left behind


def test_corruption_fails_the_checksum(tmp_path, mu):
    p = tmp_path / "ff.json"
    fp = config_fingerprint(Config())
    save_feedforward(p, mu, fp, 1)
    body = json.loads(p.read_text())
    body["mu"][5][0] += 0.001
    p.write_text(json.dumps(body))
    got, msg, n, _problem = load_feedforward(p, fp, (300, 2))
    assert got is None and n == 0 and "checksum" in msg


def test_truncated_file_is_ignored_with_a_reason(tmp_path, mu):
    p = tmp_path / "ff.json"
    fp = config_fingerprint(Config())
    save_feedforward(p, mu, fp, 1)
    p.write_text(p.read_text()[:100])
    got, msg, _, _problem = load_feedforward(p, fp, (300, 2))
    assert got is None and "unreadable" in msg


def test_a_different_config_is_not_resumed(tmp_path, mu):
    p = tmp_path / "ff.json"
    cfg = Config()
    save_feedforward(p, mu, config_fingerprint(cfg), 3)
    other = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, gamma1=(3.0, 4.0)))
    got, msg, _, _problem = load_feedforward(p, config_fingerprint(other), (300, 2))
    assert got is None and "different config" in msg
    # the bus or the log settings do not change what μ means
    same = dataclasses.replace(cfg, log=dataclasses.replace(cfg.log, flush_period_s=0.5))
    assert config_fingerprint(same) == config_fingerprint(cfg)


def test_missing_file_and_wrong_shape(tmp_path, mu):
    fp = config_fingerprint(Config())
    got, msg, _, _problem = load_feedforward(tmp_path / "none.json", fp, (300, 2))
    assert got is None and "no saved feedforward" in msg
    save_feedforward(tmp_path / "ff.json", mu, fp, 1)
    got, msg, _, _problem = load_feedforward(tmp_path / "ff.json", fp, (200, 2))
    assert got is None and "shape" in msg


def test_a_failed_write_leaves_the_old_file(tmp_path, mu, monkeypatch):
    p = tmp_path / "ff.json"
    fp = config_fingerprint(Config())
    save_feedforward(p, mu, fp, 1)
    import trms_rt.service.store as store

    def boom(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store.os, "replace", boom)
    with pytest.raises(OSError):
        save_feedforward(p, mu * 2, fp, 2)
    got, _, n, _problem = load_feedforward(p, fp, (300, 2))
    assert np.array_equal(got, mu) and n == 1


# ---------------------------------------------------------------------------- hostile state files

LIMIT = (20.0, 20.0)


def _valid_body(mu, fp, n=1):
    from trms_rt.service.store import _digest

    body = {
        "format": 1,
        "config_fingerprint": fp,
        "trials_learned": n,
        "shape": list(np.shape(mu)),
        "mu": [[float(a), float(b)] for a, b in mu],
    }
    body["sha256"] = _digest(body)
    return body


@pytest.mark.parametrize(
    "text, words",
    [
        ("[]", "not a feedforward file"),
        ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
        ('{"a": ' * 50_000 + "1" + "}" * 50_000, "nested too deeply"),
        ("null", "not a feedforward file"),
        ('"mu"', "not a feedforward file"),
        ("{}", "not a feedforward file"),
        ("\xff\xfe", "not UTF-8"),
        ('{"format": NaN}', "unreadable"),
        ("", "unreadable"),
    ],
)
def test_hostile_state_files_are_refused_and_moved_aside(tmp_path, text, words):
    p = tmp_path / "feedforward.json"
    p.write_bytes(text.encode("latin-1") if text.startswith("\xff") else text.encode())
    got, msg, n, _problem = load_feedforward(p, config_fingerprint(Config()), (300, 2), LIMIT, move_aside=True)
    assert got is None and n == 0 and words in msg and "moved aside" in msg, msg
    assert not p.exists() and len(list(tmp_path.glob("feedforward.json.rejected-*"))) == 1


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda b: b.update(trials_learned=-3), "trials_learned"),
        (lambda b: b.update(trials_learned=True), "trials_learned"),
        (lambda b: b.update(mu=[["1", 2]] * 300), "number pairs"),
        (lambda b: b.update(mu=[[1, 2, 3]] * 300), "number pairs"),
        (lambda b: b.update(mu={"a": 1}), "number pairs"),
        (lambda b: b.update(extra=1), "not a feedforward file"),
        (lambda b: b.update(format=2), "bad format"),
    ],
)
def test_ill_formed_fields_are_refused_even_with_a_valid_checksum(tmp_path, mu, change, words):
    from trms_rt.service.store import _digest

    fp = config_fingerprint(Config())
    body = _valid_body(mu, fp)
    del body["sha256"]
    change(body)
    body["sha256"] = _digest(body)
    p = tmp_path / "ff.json"
    p.write_text(json.dumps(body))
    got, msg, _, _problem = load_feedforward(p, fp, (300, 2), LIMIT)
    assert got is None and words in msg, msg
    assert p.exists()  # not moved unless asked (an operator's --resume file)


def test_a_checksum_valid_but_unbounded_mu_is_refused(tmp_path, mu):
    fp = config_fingerprint(Config())
    big = mu.copy()
    big[10, 1] = 1e6
    p = tmp_path / "ff.json"
    p.write_text(json.dumps(_valid_body(big, fp)))
    got, msg, _, _problem = load_feedforward(p, fp, (300, 2), LIMIT, move_aside=True)
    assert got is None and "exceeds ilc.feedforward_limit" in msg and "1e+06" in msg, msg
    inside = np.clip(mu, -20, 20)
    p.write_text(json.dumps(_valid_body(inside, fp)))
    assert load_feedforward(p, fp, (300, 2), LIMIT).feedforward is not None


def test_a_huge_state_file_is_not_read_into_memory(tmp_path):
    from trms_rt.service.store import MAX_STATE_BYTES

    p = tmp_path / "ff.json"
    with open(p, "wb") as fh:
        fh.truncate(MAX_STATE_BYTES + 10)
    got, msg, _, _problem = load_feedforward(p, config_fingerprint(Config()), (300, 2), LIMIT)
    assert got is None and "larger than" in msg


def test_rejected_files_never_overwrite_each_other(tmp_path):
    p = tmp_path / "feedforward.json"
    for k in range(3):
        p.write_text(f"[{k}]")
        assert load_feedforward(p, "x", (300, 2), LIMIT, move_aside=True).feedforward is None
    kept = sorted(f.read_text() for f in tmp_path.glob("feedforward.json.rejected-*"))
    assert kept == ["[0]", "[1]", "[2]"]


def test_the_q_filter_split_changes_the_fingerprint_and_across_keeps_the_files_before_it():
    import hashlib
    import json

    cfg = Config()
    parts = {name: dataclasses.asdict(getattr(cfg, name)) for name in ("control", "ilc", "reference", "trial")}
    del parts["ilc"]["q_filter_steps"]  # a file saved before the key existed
    before = hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()
    assert config_fingerprint(cfg) == before
    split = dataclasses.replace(cfg, ilc=dataclasses.replace(cfg.ilc, q_filter_steps="split"))
    assert config_fingerprint(split) != before
