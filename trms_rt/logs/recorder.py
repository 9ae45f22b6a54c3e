"""MCAP logging: every control cycle, trial summaries, events, feedforwards (reading: :mod:`trms_rt.logs.logread`).

Writing happens on a mostly idle thread behind a bounded queue: :meth:`Recorder.cycle`
never blocks (a full queue drops the record and counts it), the chunk is flushed at least
every ``flush_period_s`` so a killed process loses at most that much, and an I/O error
(disk full) never propagates into the control loop: it is reported in :attr:`Recorder.error`
and the policy decides (``continue`` without log, or ``stop``: :attr:`Recorder.failed` asks
the loop for a safe stop).

Channels (JSON messages with jsonschema schemas, Foxglove-viewable; times as {sec, nsec}):

* ``/trms/cycle``: one per control cycle (see :data:`CYCLE_FIELDS`)
* ``/trms/trial_summary``: one per trial, the ``simulate --json`` object
* ``/trms/ilc_feedforward``: the feedforward μ each trial ran with, for replay and resume
* ``/trms/event``: arm, fault, stop, update rejected, log problems
"""

from __future__ import annotations

import collections
import json
import logging
import math
import os
import threading
import time
from pathlib import Path
from typing import IO, Any, NamedTuple

from trms_rt._version import __version__

log = logging.getLogger(__name__)


class LoggedCycle(NamedTuple):
    """One control cycle as the loop hands it to the recorder (``/trms/cycle``); angles rad, rates
    rad/s, φ̂ and μ rad/s², torques N·m, commands V (or N·m), rotor speeds rad/s, times ns."""

    trial: int
    sample: int
    t_s: float
    wake_ns: int
    compute_ns: int
    yaw_rad: float
    pitch_rad: float
    yaw_rate_rad_s: float
    pitch_rate_rad_s: float
    phi_hat_yaw: float
    phi_hat_pitch: float
    mu_yaw: float
    mu_pitch: float
    torque_yaw_Nm: float
    torque_pitch_Nm: float
    command_tail: float
    command_main: float
    omega_tail_rad_s: float
    omega_main_rad_s: float
    ref_yaw_rad: float
    ref_pitch_rad: float
    learn_ref_yaw_rad: float
    learn_ref_pitch_rad: float
    saturated_tail: bool
    saturated_main: bool
    fresh: bool
    frame_status: str
    overrun: bool
    fault: str  # why the trial stopped in this cycle, or ""
    cpu_ns: int = 0  # the controller step in the loop thread's CPU time, ns (0: not measured)


def cycle_record(
    trial: int,
    sample: int,
    t_s: float,
    wake_ns: int,
    compute_ns: int,
    m: Any,
    out: Any,
    mu: tuple[float, float],
    reference: tuple[float, float],
    learning_reference: tuple[float, float],
    fresh: bool,
    status: str,
    overrun: bool,
    fault: str = "",
    cpu_ns: int = 0,
) -> LoggedCycle:
    """One cycle's record from the controller's step: ``m`` a Measurement, ``out`` its ControlOutput."""
    return LoggedCycle(
        trial,
        sample,
        t_s,
        wake_ns,
        compute_ns,
        m.yaw,
        m.pitch,
        out.rate[0],
        out.rate[1],
        out.disturbance_estimate[0],
        out.disturbance_estimate[1],
        mu[0],
        mu[1],
        out.torque_cmd[0],
        out.torque_cmd[1],
        out.command[0],
        out.command[1],
        m.omega_tail,
        m.omega_main,
        reference[0],
        reference[1],
        learning_reference[0],
        learning_reference[1],
        out.saturated[0],
        out.saturated[1],
        fresh,
        status,
        overrun,
        fault,
        cpu_ns,
    )


CYCLE_FIELDS = LoggedCycle._fields

_PAIR = {"type": "object", "properties": {"yaw": {"type": "number"}, "pitch": {"type": "number"}}}
_ROTORS = {"type": "object", "properties": {"tail": {"type": "number"}, "main": {"type": "number"}}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}

# the channels in the order the recorder registers them: MCAP channel ids 1, 2, 3, 4
TOPICS = ("/trms/cycle", "/trms/trial_summary", "/trms/ilc_feedforward", "/trms/event")

SCHEMAS: dict[str, dict] = {
    "/trms/cycle": {
        "title": "trms.Cycle",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "trial": {"type": "integer"},
            "sample": {"type": "integer"},
            "t_s": {"type": "number", "description": "time in the trial, s"},
            "wake_ns": {"type": "integer", "description": "monotonic time the cycle started, ns"},
            "compute_us": {"type": "number", "description": "controller step time, µs"},
            "cpu_us": {
                "type": "number",
                "description": "the same step in the loop thread's CPU time, µs (0: not measured); "
                "compute_us − cpu_us is time the thread did not run",
            },
            "angles_rad": _PAIR,
            "rates_rad_s": _PAIR,
            "disturbance_estimate": {**_PAIR, "description": "φ̂ of eq. 24, rad/s²"},
            "feedforward": {**_PAIR, "description": "ILC μ, rad/s²"},
            "torque_cmd_Nm": _PAIR,
            "command": {**_ROTORS, "description": "motor voltages, V"},
            "rotor_speed_rad_s": _ROTORS,
            "reference_rad": _PAIR,
            "learning_reference_rad": _PAIR,
            "error_rad": {**_PAIR, "description": "raw reference − angle"},
            "flags": {
                "type": "object",
                "properties": {
                    "saturated_tail": {"type": "boolean"},
                    "saturated_main": {"type": "boolean"},
                    "fresh": {"type": "boolean"},
                    "frame_status": {"type": "string"},
                    "overrun": {"type": "boolean"},
                    "fault": {"type": "string"},
                },
            },
        },
    },
    "/trms/trial_summary": {
        "title": "trms.TrialSummary",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "trial": {"type": "integer"},
            "rms_rad": _PAIR,
            "max_abs_error_rad": _PAIR,
            "learning_rms_rad": _PAIR,
            "saturation_share": _ROTORS,
            "steps": {"type": "array", "items": {"type": "object"}},
            "update": {"type": "string"},
            "update_reason": {"type": "string"},
            "aborted": {"type": ["string", "null"]},
            "overruns": {"type": "integer"},
            "wall_s": {"type": "number"},
        },
    },
    "/trms/ilc_feedforward": {
        "title": "trms.Feedforward",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "trial": {"type": "integer"},
            "period_s": {"type": "number"},
            "mu_yaw": {"type": "array", "items": {"type": "number"}},
            "mu_pitch": {"type": "array", "items": {"type": "number"}},
        },
    },
    "/trms/event": {
        "title": "trms.Event",
        "type": "object",
        "properties": {"timestamp": _TIME, "event": {"type": "string"}, "detail": {"type": "object"}},
    },
}


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def cycle_message(values: LoggedCycle) -> dict[str, Any]:
    """The ``/trms/cycle`` JSON object for one cycle; the reference for :func:`cycle_json`, which
    writes the same object faster."""
    v: dict[str, Any] = values._asdict()
    return {
        "trial": v["trial"],
        "sample": v["sample"],
        "t_s": v["t_s"],
        "wake_ns": v["wake_ns"],
        "compute_us": v["compute_ns"] / 1000.0,
        "cpu_us": v["cpu_ns"] / 1000.0,
        "angles_rad": {"yaw": v["yaw_rad"], "pitch": v["pitch_rad"]},
        "rates_rad_s": {"yaw": v["yaw_rate_rad_s"], "pitch": v["pitch_rate_rad_s"]},
        "disturbance_estimate": {"yaw": v["phi_hat_yaw"], "pitch": v["phi_hat_pitch"]},
        "feedforward": {"yaw": v["mu_yaw"], "pitch": v["mu_pitch"]},
        "torque_cmd_Nm": {"yaw": v["torque_yaw_Nm"], "pitch": v["torque_pitch_Nm"]},
        "command": {"tail": v["command_tail"], "main": v["command_main"]},
        "rotor_speed_rad_s": {"tail": v["omega_tail_rad_s"], "main": v["omega_main_rad_s"]},
        "reference_rad": {"yaw": v["ref_yaw_rad"], "pitch": v["ref_pitch_rad"]},
        "learning_reference_rad": {"yaw": v["learn_ref_yaw_rad"], "pitch": v["learn_ref_pitch_rad"]},
        "error_rad": {"yaw": v["ref_yaw_rad"] - v["yaw_rad"], "pitch": v["ref_pitch_rad"] - v["pitch_rad"]},
        "flags": {
            "saturated_tail": bool(v["saturated_tail"]),
            "saturated_main": bool(v["saturated_main"]),
            "fresh": bool(v["fresh"]),
            "frame_status": v["frame_status"],
            "overrun": bool(v["overrun"]),
            "fault": v["fault"],
        },
    }


# One printf template for the whole cycle object: 3x faster than building dicts for json.dumps.
# Numbers as %.9g (more than the encoders' and the float32 CAN signals' precision).
_CYCLE_TEMPLATE = (
    '{"trial":%d,"sample":%d,"t_s":%.9g,"wake_ns":%d,"compute_us":%.9g,"cpu_us":%.9g,'
    '"angles_rad":{"yaw":%.9g,"pitch":%.9g},"rates_rad_s":{"yaw":%.9g,"pitch":%.9g},'
    '"disturbance_estimate":{"yaw":%.9g,"pitch":%.9g},"feedforward":{"yaw":%.9g,"pitch":%.9g},'
    '"torque_cmd_Nm":{"yaw":%.9g,"pitch":%.9g},"command":{"tail":%.9g,"main":%.9g},'
    '"rotor_speed_rad_s":{"tail":%.9g,"main":%.9g},"reference_rad":{"yaw":%.9g,"pitch":%.9g},'
    '"learning_reference_rad":{"yaw":%.9g,"pitch":%.9g},"error_rad":{"yaw":%.9g,"pitch":%.9g},'
    '"flags":{"saturated_tail":%s,"saturated_main":%s,"fresh":%s,"frame_status":%s,"overrun":%s,"fault":%s},'
    '"timestamp":{"sec":%d,"nsec":%d}}'
)
_BOOL = ("false", "true")


def cycle_json(log_time_ns: int, v: LoggedCycle) -> bytes:
    """The ``/trms/cycle`` message (with its timestamp) as JSON bytes.

    Non-finite numbers (a fault being logged) are written as ``null``: JSON has no NaN.
    """
    text = _CYCLE_TEMPLATE % (
        v.trial,
        v.sample,
        v.t_s,
        v.wake_ns,
        v.compute_ns / 1000.0,
        v.cpu_ns / 1000.0,
        v.yaw_rad,
        v.pitch_rad,
        v.yaw_rate_rad_s,
        v.pitch_rate_rad_s,
        v.phi_hat_yaw,
        v.phi_hat_pitch,
        v.mu_yaw,
        v.mu_pitch,
        v.torque_yaw_Nm,
        v.torque_pitch_Nm,
        v.command_tail,
        v.command_main,
        v.omega_tail_rad_s,
        v.omega_main_rad_s,
        v.ref_yaw_rad,
        v.ref_pitch_rad,
        v.learn_ref_yaw_rad,
        v.learn_ref_pitch_rad,
        v.ref_yaw_rad - v.yaw_rad,
        v.ref_pitch_rad - v.pitch_rad,
        _BOOL[bool(v.saturated_tail)],
        _BOOL[bool(v.saturated_main)],
        _BOOL[bool(v.fresh)],
        json.dumps(v.frame_status),
        _BOOL[bool(v.overrun)],
        json.dumps(v.fault),
        log_time_ns // 1_000_000_000,
        log_time_ns % 1_000_000_000,
    )
    if "nan" in text or "inf" in text:  # no key has these; a fault string may (then only slower)
        return _cycle_json_slow(log_time_ns, v)
    return text.encode()


def _cycle_json_slow(log_time_ns: int, v: LoggedCycle) -> bytes:
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(y) for k, y in x.items()}
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x

    msg = clean(cycle_message(v))
    msg["timestamp"] = _stamp(log_time_ns)
    return json.dumps(msg).encode()


class Recorder:
    """Background MCAP writer.

    Parameters
    ----------
    output : path or binary stream
    metadata : dict of str
        Written as MCAP metadata ``trms-rt``.
    attachments : dict name → (media type, bytes)
        E.g. the config and the DBC.
    policy : "continue" or "stop"
        What an I/O error means for the loop (see :attr:`failed`).
    queue_size : int
        Records buffered for the writer thread.
    flush_period_s : float
        Longest time between chunk flushes, s: what a killed process loses at most.
    wait_when_full : bool
        Wait for room instead of dropping (only where there is no deadline: offline, lockstep).
    """

    def __init__(
        self,
        output: str | Path | IO[bytes],
        metadata: dict[str, str] | None = None,
        attachments: dict[str, tuple[str, bytes]] | None = None,
        policy: str = "continue",
        queue_size: int = 8192,
        flush_period_s: float = 1.0,
        wait_when_full: bool = False,
    ):
        self._output = output
        self.metadata = {"version": __version__, **(metadata or {})}
        self.attachments = attachments or {}
        self.policy = policy
        self.flush_period_s = flush_period_s
        self.poll_period_s = min(0.02, flush_period_s / 4)
        self.queue_size = queue_size
        self.wait_when_full = wait_when_full
        # deque append/popleft are atomic: the loop never takes a lock or wakes the writer
        self.q: collections.deque = collections.deque()
        self._closing = False
        self.dropped = 0
        self.written = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._started = threading.Event()
        self._stream: IO[bytes] | None = None

    # ------------------------------------------------------------------ hot path (control loop)

    def cycle(self, log_time_ns: int, values: LoggedCycle) -> None:
        """Enqueue one cycle record (order :data:`CYCLE_FIELDS`).

        Never blocks in real time: a full queue drops the record and counts it. With
        ``wait_when_full`` (offline and lockstep runs, where no deadline exists) it waits
        for room instead, so a faster-than-real-time run loses nothing.
        """
        if len(self.q) < self.queue_size:
            self.q.append((0, log_time_ns, values))
        elif self.wait_when_full and self.error is None:
            self._put((0, log_time_ns, values))
        else:
            self.dropped += 1

    @property
    def failed(self) -> bool:
        """True when logging failed and the policy asks the loop for a safe stop."""
        return self.error is not None and self.policy == "stop"

    # ------------------------------------------------------------------ occasional records

    def trial_summary(self, log_time_ns: int, summary: dict) -> None:
        self._put((1, log_time_ns, summary))

    def feedforward(self, log_time_ns: int, trial: int, period_s: float, mu) -> None:
        self._put(
            (
                2,
                log_time_ns,
                {
                    "trial": trial,
                    "period_s": period_s,
                    "mu_yaw": [float(x) for x in mu[:, 0]],
                    "mu_pitch": [float(x) for x in mu[:, 1]],
                },
            )
        )

    def event(self, log_time_ns: int, name: str, **detail: Any) -> None:
        self._put((3, log_time_ns, {"event": name, "detail": detail}))

    def _put(self, item) -> None:
        deadline = time.monotonic() + 1.0  # may wait a little for room, never forever
        while len(self.q) >= self.queue_size and time.monotonic() < deadline and self._thread.is_alive():
            time.sleep(0.0005)
        if len(self.q) < self.queue_size:
            self.q.append(item)
        else:
            self.dropped += 1

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> Recorder:
        self._thread.start()
        self._started.wait(5.0)
        return self

    def close(self, timeout_s: float = 30.0) -> dict:
        """Finish the file (index, summary) and stop the thread; returns the statistics."""
        self._closing = True
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        if self._thread.is_alive() and self.error is None:  # stuck in the file system: say so, count what is lost
            left = len(self.q)
            self.dropped += left
            self.error = (
                f"logging to {self._output!s} did not finish within {timeout_s:g} s ({left} records not "
                "written): the file system is not answering"
            )
            log.error("trms-rt: %s", self.error)
        return {"written": self.written, "dropped": self.dropped, "error": self.error}

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _run(self) -> None:
        """The writer thread: open the log, write queued records until closed, finish the file."""
        opened = self._open_writer()
        self._started.set()
        writer, channels = opened if opened is not None else (None, {})
        seq = [0, 0, 0, 0]
        last_flush = time.monotonic()
        while True:
            if not self.q:
                if self._closing:
                    break
                time.sleep(self.poll_period_s)  # mostly idle: wakes a few times per flush period
            else:
                kind, t_ns, payload = self.q.popleft()
                if self.error is None and writer is not None:
                    self._write(writer, channels[kind], seq, kind, t_ns, payload)
                    os.sched_yield()  # releases the GIL after every record: the loop thread never waits long
                else:
                    self.dropped += 1  # logging is off after an error: counted, never silent
            if self.error is None and writer is not None and time.monotonic() - last_flush >= self.flush_period_s:
                try:
                    writer.flush()  # closes the chunk: a killed process loses at most this period
                except OSError as exc:
                    self._fail(exc)
                last_flush = time.monotonic()
        if writer is not None and self.error is None:
            self._finish(writer, channels[3], seq[3])
        if isinstance(self._output, (str, Path)) and self._stream is not None:
            try:
                self._stream.close()
            except OSError:
                pass

    def _open_writer(self) -> tuple[Any, dict[int, int]] | None:
        """The MCAP writer with its schemas, channels, metadata and attachments; None after a failure."""
        from mcap.writer import CompressionType, Writer

        try:
            if isinstance(self._output, (str, Path)):
                # never over another file, even one a second run created after the CLI's check ("x");
                # a device (/dev/null, /dev/full) or an empty file (nothing to lose) is opened as it is
                out = Path(self._output)
                reuse = out.is_char_device() or (out.is_file() and out.stat().st_size == 0)
                self._stream = open(out, "wb" if reuse else "xb")
            else:
                self._stream = self._output
            writer = Writer(self._stream, compression=CompressionType.ZSTD, chunk_size=512 * 1024)
            writer.start(profile="", library=f"trms-rt {__version__}")
            channels = {}
            for kind, topic in enumerate(TOPICS):
                sid = writer.register_schema(
                    name=SCHEMAS[topic]["title"], encoding="jsonschema", data=json.dumps(SCHEMAS[topic]).encode()
                )
                channels[kind] = writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            writer.add_metadata("trms-rt", self.metadata)
            now = time.time_ns()
            for name, (media, data) in self.attachments.items():
                writer.add_attachment(create_time=now, log_time=now, name=name, media_type=media, data=data)
            writer.flush()
        except OSError as exc:
            self._fail(exc)
            return None
        return writer, channels

    def _write(self, writer: Any, channel: int, seq: list[int], kind: int, t_ns: int, payload: Any) -> None:
        """One queued record into the file (kind 0: a cycle, else an event-like record)."""
        data = cycle_json(t_ns, payload) if kind == 0 else json.dumps({**payload, "timestamp": _stamp(t_ns)}).encode()
        try:
            writer.add_message(channel, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq[kind])
            seq[kind] += 1
            self.written += 1
        except OSError as exc:
            self._fail(exc)

    def _finish(self, writer: Any, events: int, sequence: int) -> None:
        """The dropped-records event (if any) and the MCAP footer."""
        try:
            if self.dropped:
                now = time.time_ns()
                record = {"event": "log_dropped", "detail": {"records": self.dropped}, "timestamp": _stamp(now)}
                writer.add_message(
                    events, log_time=now, publish_time=now, data=json.dumps(record).encode(), sequence=sequence
                )
            writer.finish()
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        if self.error is None:
            self.error = f"logging to {self._output!s} failed: {exc.strerror or exc}; policy {self.policy}"

            log.error("trms-rt: %s", self.error)
        self._started.set()


def log_summary(path: Path | str, stats: dict) -> str:
    """One line on a closed log (``Recorder.close()``'s stats): records written and dropped, the error if any."""
    return f"log {path}: {stats['written']} records written, {stats['dropped']} dropped" + (
        f", ERROR: {stats['error']}" if stats["error"] else ""
    )
