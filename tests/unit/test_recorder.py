"""The MCAP recorder: channels and schemas, never blocking, flush period, I/O errors, recovery."""

from __future__ import annotations

import errno
import io
import json
import threading
import time

import pytest
from mcap.reader import make_reader

from trms_rt.logs.logread import read_log, recover
from trms_rt.logs.recorder import CYCLE_FIELDS, SCHEMAS, LoggedCycle, Recorder


def cycle_values(trial: int, sample: int) -> LoggedCycle:
    v = dict.fromkeys(CYCLE_FIELDS, 0.0)
    v.update(
        trial=trial,
        sample=sample,
        t_s=sample * 0.01,
        wake_ns=sample,
        compute_ns=12_000,
        yaw_rad=0.1 * sample,
        pitch_rad=-0.2,
        ref_yaw_rad=0.4,
        ref_pitch_rad=0.0,
        saturated_tail=sample % 2 == 0,
        saturated_main=False,
        fresh=True,
        frame_status="OK",
        overrun=False,
        fault="",
    )
    return LoggedCycle(**v)


def write_cycles(rec: Recorder, n: int, trial: int = 1, t0_ns: int = 1_000_000_000) -> None:
    for i in range(n):
        rec.cycle(t0_ns + i * 10_000_000, cycle_values(trial, i))


class SlowStream(io.RawIOBase):
    """A file that blocks every write until released (a stalled disk)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.data = bytearray()

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        self.release.wait()
        self.data += bytes(b)
        return len(b)

    def tell(self) -> int:
        return len(self.data)


class FullDisk(io.RawIOBase):
    """A file that accepts ``capacity`` bytes, then fails with ENOSPC."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.size = 0

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        if self.size + len(b) > self.capacity:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.size += len(b)
        return len(b)

    def tell(self) -> int:
        return self.size


def test_channels_schemas_and_messages_read_back_with_the_mcap_reader(tmp_path):
    path = tmp_path / "log.mcap"
    with Recorder(
        path, metadata={"config": "x.yaml"}, attachments={"config.yaml": ("application/yaml", b"a: 1\n")}
    ) as rec:
        write_cycles(rec, 50)
        rec.trial_summary(2_000_000_000, {"trial": 1, "rms_rad": {"yaw": 0.1, "pitch": 0.2}})
        rec.event(2_000_000_000, "arm", by="test")
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None  # indexed: the seeking reader works
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == set(SCHEMAS)
        for ch in topics.values():
            assert ch.message_encoding == "json"
            assert summary.schemas[ch.schema_id].encoding == "jsonschema"
            json.loads(summary.schemas[ch.schema_id].data)
        msgs = [(c.topic, json.loads(m.data), m.log_time) for _, c, m in reader.iter_messages()]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        att = {a.name: a.data for a in reader.iter_attachments()}
    cycles = [m for t, m, _ in msgs if t == "/trms/cycle"]
    assert [c["sample"] for c in cycles] == list(range(50))
    c7 = cycles[7]
    assert c7["angles_rad"] == {"yaw": pytest.approx(0.7), "pitch": -0.2}
    assert c7["error_rad"]["yaw"] == pytest.approx(0.4 - 0.7)
    assert c7["timestamp"] == {"sec": 1, "nsec": 70_000_000}
    assert c7["compute_us"] == pytest.approx(12.0)
    assert c7["flags"]["saturated_tail"] is False and cycles[8]["flags"]["saturated_tail"] is True
    assert [m for t, m, _ in msgs if t == "/trms/event"][0]["detail"] == {"by": "test"}
    assert meta["trms-rt"]["config"] == "x.yaml" and "version" in meta["trms-rt"]
    assert att == {"config.yaml": b"a: 1\n"}


def test_enqueue_never_blocks_and_drops_are_counted_and_logged():
    stream = SlowStream()
    rec = Recorder(stream, queue_size=64)
    threading.Thread(target=rec.start, daemon=True).start()  # the header write blocks on the stalled disk
    time.sleep(0.05)
    t = time.perf_counter()
    write_cycles(rec, 500)
    elapsed = time.perf_counter() - t
    assert rec.dropped >= 500 - 64 - 1
    assert elapsed < 0.5, f"500 enqueues on a stalled writer took {elapsed:.3f} s"
    stream.release.set()
    stats = rec.close()
    assert stats["dropped"] == rec.dropped and stats["error"] is None
    reader = make_reader(io.BytesIO(bytes(stream.data)))
    events = [json.loads(m.data) for _, c, m in reader.iter_messages(topics=["/trms/event"])]
    assert events[-1]["event"] == "log_dropped" and events[-1]["detail"]["records"] == stats["dropped"]


def test_a_killed_writer_loses_at_most_the_flush_period(tmp_path):
    path = tmp_path / "live.mcap"
    rec = Recorder(path, flush_period_s=0.2).start()
    write_cycles(rec, 300)
    time.sleep(0.6)  # > flush period + one idle tick: the chunk must be on disk now
    log = read_log(path)  # the file is not finished: read front to back
    assert not log.indexed
    assert len(log.messages["/trms/cycle"]) == 300
    rec.close()
    assert read_log(path).indexed


@pytest.mark.parametrize("policy, failed", [("continue", False), ("stop", True)])
def test_disk_full_is_reported_and_the_policy_decides(policy, failed):
    rec = Recorder(FullDisk(capacity=20_000), policy=policy, flush_period_s=0.05).start()
    for _ in range(40):
        write_cycles(rec, 100)  # never raises into the caller
        time.sleep(0.01)
    deadline = time.monotonic() + 5
    while rec.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rec.error is not None and "No space left" in rec.error and policy in rec.error
    assert rec.failed is failed
    write_cycles(rec, 100)  # after the error: still no exception, records counted as dropped
    stats = rec.close()
    assert stats["dropped"] > 0 and stats["error"] == rec.error


def test_recover_rewrites_a_truncated_file_into_an_indexed_one(tmp_path):
    path = tmp_path / "full.mcap"
    with Recorder(path, flush_period_s=0.05) as rec:
        for k in range(5):
            write_cycles(rec, 200, trial=1, t0_ns=1_000_000_000 + k * 2_000_000_000)
            time.sleep(0.15)  # separate chunks
    data = path.read_bytes()
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(data[: int(len(data) * 0.7)])  # the tail (a chunk, the index) is gone
    assert not read_log(killed).indexed
    fixed = tmp_path / "fixed.mcap"
    report = recover(killed, fixed)
    assert report["truncated_tail"] is True
    with open(fixed, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None
        n = sum(1 for _ in reader.iter_messages(topics=["/trms/cycle"]))
    assert n == report["messages"]["/trms/cycle"]
    assert 200 <= n < 1000


def test_cycle_json_is_the_reference_message_and_writes_nan_as_null():
    from trms_rt.logs.recorder import _stamp, cycle_json, cycle_message

    v = cycle_values(3, 17)
    ref = cycle_message(v)
    ref["timestamp"] = _stamp(5_123_456_789)
    got = json.loads(cycle_json(5_123_456_789, v))
    assert got.keys() == ref.keys()
    for key, val in ref.items():
        if key == "flags" or not isinstance(val, dict):
            assert got[key] == val
        else:
            assert got[key] == pytest.approx(val, rel=1e-8)  # numbers as %.9g
    bad = list(v)
    bad[CYCLE_FIELDS.index("pitch_rad")] = float("nan")
    bad[CYCLE_FIELDS.index("command_main")] = float("inf")
    msg = json.loads(cycle_json(0, LoggedCycle(*bad)))  # strict JSON: NaN/Inf would not parse in other tools
    assert msg["angles_rad"]["pitch"] is None and msg["command"]["main"] is None and msg["error_rad"]["pitch"] is None


def test_offline_runs_wait_for_room_instead_of_dropping(tmp_path):
    path = tmp_path / "lossless.mcap"
    with Recorder(path, queue_size=64, wait_when_full=True) as rec:
        write_cycles(rec, 5000)
    assert rec.dropped == 0 and rec.written == 5000
    assert [c["sample"] for c in read_log(path).messages["/trms/cycle"]] == list(range(5000))


class Stuck(io.BytesIO):
    """A file whose writes never return (a hung network file system), until released."""

    def __init__(self) -> None:
        super().__init__()
        self.release = threading.Event()

    def write(self, b) -> int:
        self.release.wait()
        return super().write(b)


def test_a_writer_stuck_in_the_file_system_is_an_error_that_counts_what_is_lost():
    out = Stuck()
    rec = Recorder(out).start()  # waits up to 5 s for the header to be written, then lets the run go on
    for i in range(50):
        rec.cycle(i, LoggedCycle(*((1, i, i * 0.01, i, 1000) + (0.1,) * 18 + (False, False, True, "ok", False, ""))))
    stats = rec.close(timeout_s=0.3)
    assert stats["written"] == 0 and stats["dropped"] == 50
    assert "did not finish within 0.3 s" in stats["error"] and "50 records not written" in stats["error"]
    out.release.set()  # let the stuck writer thread go


def test_a_log_that_appears_after_the_check_is_not_written_over(tmp_path):
    p = tmp_path / "raced.mcap"
    rec = Recorder(p)
    p.write_bytes(b"another run's log")  # created between the CLI's check and the writer's open
    rec.start()
    stats = rec.close()
    assert p.read_bytes() == b"another run's log"
    assert stats["error"] and "exists" in stats["error"]
