"""Log tools on hostile and damaged files: a LogError with a reason, never a traceback or a lost input."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from trms_rt.cli import main
from trms_rt.errors import LogError
from trms_rt.logs.logread import MCAP_MAGIC, read_log, recover
from trms_rt.logs.recorder import LoggedCycle, Recorder
from trms_rt.offline.logtools import log_info_text
from trms_rt.offline.report import report_data


def run(*argv):
    import io

    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), out, err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def good_log(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("log") / "good.mcap"
    with Recorder(p, metadata={"config": "x"}) as rec:
        for i in range(400):
            rec.cycle(
                i * 10_000_000,
                LoggedCycle(*((1, i, i * 0.01, i, 1000) + (0.1,) * 18 + (False, False, True, "ok", False, ""))),
            )
        rec.trial_summary(4_000_000_000, {"trial": 1})
    return p


def foreign_log(path: Path) -> Path:
    """An MCAP file from another tool: binary payloads on our topic names and on its own."""
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(name="x", encoding="protobuf", data=b"\x00\x01")
        for topic in ("/trms/cycle", "/camera"):
            ch = w.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)
            for i in range(5):
                w.add_message(ch, log_time=i, data=bytes([0xFF, i, 0x00]), publish_time=i)
        w.finish()
    return path


def test_another_tools_mcap_is_read_with_problems_not_a_traceback(tmp_path):
    p = foreign_log(tmp_path / "other.mcap")
    text, ok = log_info_text(p)
    assert not ok and "5 message(s) on /trms/cycle are not JSON objects" in text and "/camera" in text
    code, _, err = run("report", str(p), "-o", str(tmp_path / "r"))
    assert code == 2 and "no /trms/cycle records" in err


def test_report_on_a_log_without_cycles_or_without_that_trial(tmp_path, good_log):
    empty = tmp_path / "empty.mcap"
    with Recorder(empty):
        pass
    code, _, err = run("report", str(empty), "-o", str(tmp_path / "r"))
    assert code == 2 and "no /trms/cycle records" in err
    code, _, err = run("report", str(good_log), "--trial", "99", "-o", str(tmp_path / "r"))
    assert code == 2 and "--trial 99 is not in" in err
    (tmp_path / "afile").write_text("x")
    code, _, err = run("report", str(good_log), "-o", str(tmp_path / "afile"))
    assert code == 2 and "is not a directory" in err and (tmp_path / "afile").read_text() == "x"


def test_report_never_writes_over_another_logs_report_or_through_a_symlink(tmp_path, good_log):
    pytest.importorskip("matplotlib")
    out = tmp_path / "r"
    code, first, err = run("report", str(good_log), "-o", str(out))
    assert code == 0, err
    code, again, err = run("report", str(good_log), "-o", str(out))  # the same log again: replaced
    assert code == 0 and again == first, err
    other = tmp_path / "other.mcap"
    other.write_bytes(good_log.read_bytes())
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, _, err = run("report", str(other), "-o", str(out))
    assert code == 2 and "holds the report of 'good.mcap'" in err, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    victim = tmp_path / "victim.png"
    victim.write_bytes(b"keep")
    figure = out / "convergence.png"
    figure.unlink()
    figure.symlink_to(victim)
    code, _, err = run("report", str(good_log), "-o", str(out))
    assert code == 0 and victim.read_bytes() == b"keep" and not figure.is_symlink(), err
    (out / "summary.md").write_text("my notes\n")
    code, _, err = run("report", str(good_log), "-o", str(out))
    assert code == 2 and "no report" in err and (out / "summary.md").read_text() == "my notes\n"
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


def test_recover_never_writes_over_its_input(tmp_path, good_log):
    src = tmp_path / "k.mcap"
    src.write_bytes(good_log.read_bytes())
    size = src.stat().st_size
    os.symlink(src, tmp_path / "sym.mcap")
    os.link(src, tmp_path / "hard.mcap")
    for dst in (src, tmp_path / "sym.mcap", tmp_path / "hard.mcap"):
        code, _, err = run("log", "recover", str(src), str(dst))
        assert code == 2 and "is the input" in err
        code, _, err = run("log", "recover", str(dst), str(src))
        assert code == 2 and "is the input" in err
    assert src.stat().st_size == size and read_log(src).messages["/trms/cycle"]


@pytest.mark.parametrize(
    "dst, words",
    [
        ("missing/x.mcap", "does not exist"),
        (".", "already exists"),
        ("/dev/full", "already exists"),
        ("/dev/null", "already exists"),
    ],
)
def test_recover_refuses_outputs_it_cannot_or_must_not_write(tmp_path, good_log, dst, words):
    target = dst if dst.startswith("/") or dst == "." else str(tmp_path / dst)
    code, _, err = run("log", "recover", str(good_log), target)
    assert code == 2 and words in err, err


def test_recover_on_random_bytes_is_unusable_input(tmp_path):
    p = tmp_path / "rand.mcap"
    p.write_bytes(os.urandom(4096))
    code, _, err = run("log", "recover", str(p), str(tmp_path / "out.mcap"))
    assert code == 2 and "not an MCAP file" in err and not (tmp_path / "out.mcap").exists()
    code, _, err = run("log", "info", str(p))
    assert code == 2 and "not an MCAP file" in err


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(0, 100_000), junk=st.binary(max_size=64))
def test_any_truncation_or_damage_reads_or_is_a_log_error(tmp_path_factory, good_log, cut, junk):
    data = good_log.read_bytes()
    cut %= len(data)
    d = tmp_path_factory.mktemp("fz")
    p = d / "d.mcap"
    p.write_bytes(data[:cut] + junk + data[cut + len(junk) :] if cut % 2 else data[:cut])
    for fn in (
        lambda: log_info_text(p),
        lambda: read_log(p),
        lambda: recover(p, d / "out.mcap"),
        lambda: report_data(p),
    ):
        try:
            fn()
        except LogError:
            pass


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.binary(max_size=512))
def test_any_bytes_after_the_magic_read_or_are_a_log_error(tmp_path_factory, body):
    d = tmp_path_factory.mktemp("fz")
    p = d / "m.mcap"
    p.write_bytes(MCAP_MAGIC + body)
    for fn in (lambda: log_info_text(p), lambda: recover(p, d / "out.mcap")):
        try:
            fn()
        except LogError:
            pass


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    msgs=st.lists(
        st.recursive(
            st.none() | st.integers() | st.text(max_size=5) | st.floats(),
            lambda i: (
                st.lists(i, max_size=3)
                | st.dictionaries(
                    st.sampled_from(
                        ["trial", "sample", "timestamp", "event", "detail", "t_s", "angles_rad", "steps", "rms_rad"]
                    ),
                    i,
                    max_size=4,
                )
            ),
        ),
        min_size=1,
        max_size=6,
    ),
    topic=st.sampled_from(["/trms/cycle", "/trms/event", "/trms/trial_summary"]),
)
def test_json_of_the_wrong_shape_on_our_topics_is_a_problem_or_a_log_error(tmp_path_factory, msgs, topic):
    d = tmp_path_factory.mktemp("fz")
    p = d / "j.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
        ch = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for i, m in enumerate(msgs):
            w.add_message(ch, log_time=i, data=json.dumps(m).encode(), publish_time=i)
        w.finish()
    log_info_text(p)
    try:
        report_data(p)
    except LogError:
        pass


def test_a_symlink_loop_is_a_message_for_every_log_tool(tmp_path):
    (tmp_path / "a.mcap").symlink_to(tmp_path / "b.mcap")
    (tmp_path / "b.mcap").symlink_to(tmp_path / "a.mcap")
    loop = str(tmp_path / "a.mcap")
    for argv in (
        ("log", "info", loop),
        ("report", loop, "-o", str(tmp_path / "r")),
        ("identify", "-o", str(tmp_path / "rig.yaml"), loop),
        ("log", "recover", loop, str(tmp_path / "out.mcap")),
    ):
        code, _, err = run(*argv)
        assert code == 2 and "not found" in err and "unexpected" not in err, (argv, err)


def test_a_log_path_that_is_a_fifo_or_a_dangling_symlink_is_refused_before_the_run(tmp_path):
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "dangling.mcap").symlink_to(tmp_path / "nowhere" / "x.mcap")
    for name, words in (("fifo", "is not a file"), ("dangling.mcap", "symlink to nowhere")):
        code, _, err = run("simulate", "-n", "1", "--no-progress", "--log", str(tmp_path / name))
        assert code == 2 and words in err, err


def test_recover_never_replaces_an_output_made_while_it_ran(tmp_path, good_log, monkeypatch):
    import trms_rt.newfile as newfile

    dst = tmp_path / "out.mcap"
    real_link = newfile.os.link

    def racing_link(a, b):  # another run creates the output between the check and the link
        Path(b).write_bytes(b"someone else's log")
        return real_link(a, b)

    monkeypatch.setattr(newfile.os, "link", racing_link)
    code, _, err = run("log", "recover", str(good_log), str(dst))
    assert code == 2 and "made while this ran" in err, err
    assert dst.read_bytes() == b"someone else's log"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def _first_chunk_offset(data: bytes) -> int:
    """Byte offset of the first Chunk record (opcode 0x06) of an MCAP file."""
    pos = len(MCAP_MAGIC)
    while data[pos] != 0x06:
        pos += 9 + int.from_bytes(data[pos + 1 : pos + 9], "little")
    return pos


PEAK = """
import atexit, runpy, sys
def peak():  # VmHWM of this process image: not the fork's copy of the parent, which ru_maxrss counts too
    line = next(l for l in open("/proc/self/status") if l.startswith("VmHWM"))
    sys.stderr.write("PEAK_KB " + line.split()[1] + "\\n")
atexit.register(peak)
sys.argv = ["trms-rt", *sys.argv[1:]]
runpy.run_module("trms_rt", run_name="__main__", alter_sys=True)
"""


def _peak_rss_mb(*argv: str) -> tuple[int, float, str]:
    """Run ``trms-rt ARGV`` in its own process: exit code, its peak resident memory in MB, stderr."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", PEAK, *argv], capture_output=True, text=True, timeout=120)
    kb = [int(line.split()[1]) for line in proc.stderr.splitlines() if line.startswith("PEAK_KB ")]
    assert kb, proc.stderr[-2000:]
    return proc.returncode, kb[-1] / 1024, proc.stderr


@pytest.mark.slow
def test_a_chunk_that_claims_gigabytes_costs_no_more_than_it_holds(tmp_path, good_log):
    """A 61 KB file whose zstd chunk claims 2e9 bytes took 2 GB in log info, recover, report and replay."""
    data = bytearray(good_log.read_bytes())
    at = _first_chunk_offset(bytes(data)) + 9 + 16  # opcode, length, start and end time: uncompressed_size
    data[at : at + 8] = (2_000_000_000).to_bytes(8, "little")
    bomb = tmp_path / "bomb.mcap"
    bomb.write_bytes(bytes(data))
    for argv in (("log", "info", str(bomb)), ("log", "recover", str(bomb), str(tmp_path / "out.mcap"))):
        code, peak_mb, err = _peak_rss_mb(*argv)
        assert code in (0, 1, 2) and "Traceback" not in err and "bug" not in err, err
        assert peak_mb < 300, f"{argv[:2]}: {peak_mb:.0f} MB"
    text, ok = log_info_text(bomb)
    assert not ok and "claims 2000000000 bytes" in text


def test_chunks_that_overlap_in_time_are_merged_in_bounded_memory(tmp_path, monkeypatch):
    """Chunks whose times all overlap made the merge hold every message (775 MB for a 39 MB file)."""
    import heapq

    from trms_rt.logs import logread

    path = tmp_path / "overlap.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=2000)
        w.start()
        ch = w.register_channel(topic="/trms/event", message_encoding="json", schema_id=0)
        for k in range(3000):  # every chunk spans [0, 1e12]: each starts before any other ends
            t = 0 if k % 2 == 0 else 10**12 - k
            w.add_message(ch, log_time=t, data=json.dumps({"event": "x", "k": k}).encode(), publish_time=t)
        w.finish()
    monkeypatch.setattr(logread, "MERGE_LIMIT", 200)
    deepest = 0
    push = heapq.heappush

    def counting_push(heap, item):
        nonlocal deepest
        push(heap, item)
        deepest = max(deepest, len(heap))

    monkeypatch.setattr(logread.heapq, "heappush", counting_push)
    records = list(logread.iter_log(path))
    messages = [r for r in records if r.kind == "message"]
    assert len(messages) == 3000  # nothing lost
    assert deepest < 200 + 200  # the bound plus one chunk's messages
    assert any(r.kind == "problem" and "overlap" in r.name for r in records)


def test_export_skips_cycles_that_no_run_wrote_and_caps_what_it_keeps(tmp_path):
    """Forged cycle messages: a trial number no run uses, a bool, a huge text; export names them, no traceback."""
    import json

    import scipy.io

    p = tmp_path / "forged.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(name="trms.Cycle", encoding="jsonschema", data=b"{}")
        ch = w.register_channel(topic="/trms/cycle", message_encoding="json", schema_id=sid)
        good = {
            "trial": 1,
            "sample": 0,
            "angles_rad": {"yaw": 0.1, "pitch": "x"},
            "flags": {"frame_status": "y" * 10**5},
        }
        for i, msg in enumerate([good, {**good, "trial": -1}, {**good, "trial": True}, {**good, "trial": 10**30}]):
            w.add_message(ch, log_time=i, data=json.dumps(msg).encode(), publish_time=i)
        w.finish()
    code, out, err = run("log", "export", str(p), "-o", str(tmp_path / "f.mat"))
    assert code == 1 and "3 /trms/cycle message(s) without a trial number" in err and "Traceback" not in err
    m = scipy.io.loadmat(tmp_path / "f.mat", squeeze_me=True, struct_as_record=False)
    t = m["trial_1"]
    assert float(t.yaw_rad) == 0.1 and str(t.pitch_rad) == "nan" and len(str(t.frame_status)) == 200
