"""Reading damaged logs: a damaged chunk is skipped and named, never passed on with wrong values."""

from __future__ import annotations

import io
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader, breakup_chunk

from trms_rt.cli import main
from trms_rt.errors import LogError
from trms_rt.logs.logread import iter_log, read_log, recover
from trms_rt.logs.recorder import LoggedCycle, Recorder


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), out, err)
    return code, out.getvalue(), err.getvalue()


def cycle(trial: int, i: int) -> LoggedCycle:
    return LoggedCycle(*((trial, i, i * 0.01, i, 1000) + (0.1 * i,) * 18 + (False, False, True, "ok", False, "")))


@pytest.fixture(scope="module")
def chunked_log(tmp_path_factory) -> Path:
    """Two trials of 300 cycles written in bursts, so the recorder closes several chunks."""
    p = tmp_path_factory.mktemp("log") / "chunked.mcap"
    with Recorder(p, attachments={"config.yaml": ("text/yaml", b"a: 1\n")}, flush_period_s=0.02) as rec:
        for trial in (1, 2):
            for burst in range(6):
                for i in range(burst * 50, burst * 50 + 50):
                    rec.cycle(int((trial * 10 + i * 0.01) * 1e9), cycle(trial, i))
                time.sleep(0.06)  # the writer flushes: one chunk per burst
            rec.trial_summary(int((trial * 10 + 3) * 1e9), {"trial": trial})
    return p


def chunk_contents(path: Path) -> list[tuple[int, int, set[bytes]]]:
    """(offset, length, message payloads) of every chunk, read by the mcap library itself."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
        out = []
        for ci in summary.chunk_indexes:
            fh.seek(ci.chunk_start_offset)
            chunk = next(iter(StreamReader(fh, skip_magic=True, emit_chunks=True).records))
            data = {r.data for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)}
            out.append((ci.chunk_start_offset, ci.chunk_length, data))
    return out


def payloads(path: Path) -> dict[bytes, str]:
    with open(path, "rb") as fh:
        return {m.data: ch.topic for _, ch, m in make_reader(fh).iter_messages()}


def test_the_fixture_has_several_chunks_with_messages(chunked_log):
    chunks = [c for c in chunk_contents(chunked_log) if c[2]]
    assert len(chunks) >= 4


def test_one_flipped_byte_skips_that_chunk_alone_and_names_it(tmp_path, chunked_log):
    chunks = [c for c in chunk_contents(chunked_log) if len(c[2]) > 10]
    offset, length, lost = chunks[1]
    data = bytearray(chunked_log.read_bytes())
    data[offset + length - 40] ^= 0x01  # inside the compressed records: the library itself would decode it
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    log = read_log(bad)
    good = read_log(chunked_log)
    n_good = sum(len(v) for v in good.messages.values())
    assert sum(len(v) for v in log.messages.values()) == n_good - len(lost)
    assert any(f"chunk at byte {offset} " in p and "damaged" in p for p in log.problems), log.problems
    assert log.attachments == good.attachments  # the rest of the file is still read

    # recover keeps every other chunk, says which it left out, and its output reads clean
    out = tmp_path / "recovered.mcap"
    rep = recover(bad, out)
    assert sum(rep["messages"].values()) == n_good - len(lost)
    assert len(rep["damaged_chunks"]) == 1 and f"chunk at byte {offset} " in rep["damaged_chunks"][0]
    assert read_log(out).problems == []

    # and the tools say so rather than reporting from it silently
    code, text, _ = run("log", "info", str(bad))
    assert code == 1 and f"chunk at byte {offset} " in text
    code, _, err = run("log", "recover", str(bad), str(tmp_path / "again.mcap"))
    assert code == 0 and "left out: chunk at byte" in err
    code, _, err = run("report", str(bad), "-o", str(tmp_path / "report"))
    assert code == 0 and "warning" in err and f"chunk at byte {offset} " in err
    assert f"chunk at byte {offset} " in (tmp_path / "report" / "summary.md").read_text()


def test_a_damaged_index_falls_back_to_reading_front_to_back(tmp_path, chunked_log):
    data = bytearray(chunked_log.read_bytes())
    data[len(data) - 120] ^= 0x10  # in the summary section, before the footer
    bad = tmp_path / "bad_index.mcap"
    bad.write_bytes(bytes(data))
    log = read_log(bad)
    assert not log.indexed and any("index (summary section) is damaged" in p for p in log.problems)
    assert {k: len(v) for k, v in log.messages.items()} == {
        k: len(v) for k, v in read_log(chunked_log).messages.items()
    }


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(1, 255)), min_size=1, max_size=4))
def test_damage_anywhere_never_passes_a_wrong_message_on(chunked_log, flips):
    original = payloads(chunked_log)
    data = bytearray(chunked_log.read_bytes())
    for where, mask in flips:
        data[8 + int(where * (len(data) - 16))] ^= mask  # anywhere but the magic at both ends
    path = chunked_log.with_name(f"flipped-{abs(hash(tuple(flips)))}.mcap")
    path.write_bytes(bytes(data))
    try:
        for rec in iter_log(path):
            if rec.kind == "message":
                assert rec.raw.data in original, "a damaged message was passed on"
                assert original[rec.raw.data] == rec.name or rec.name not in ("/trms/cycle",)
    except LogError:
        pass
    finally:
        path.unlink()
