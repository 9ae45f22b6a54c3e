"""DBC-driven frame codec: the DBC in ``config/`` is the single source of truth.

:class:`Protocol` is built once from a cantools database; encoding and decoding are pure
functions of their inputs. Values are checked against the DBC's ranges in both
directions: out-of-range or non-finite values are never sent, and decoded values outside
the DBC range are reported as invalid.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from trms_rt.errors import ConfigError, DbcError
from trms_rt.protocol.e2e import COUNTER_MODULO, crc_ok, protect


class NodeState(enum.IntEnum):
    """ANG_NodeState: what the I/O node says it is doing."""

    BOOT = 0
    READY = 1  # disarmed, outputs 0 V
    ARMED = 2
    TIMEOUT_ZEROED = 3  # outputs zeroed by its command timeout; needs Disarmed, then Armed
    FAULT = 4


class Nmt(enum.IntEnum):
    """CANopen NMT states carried by the heartbeats."""

    BOOTUP = 0
    STOPPED = 4
    OPERATIONAL = 5
    PREOPERATIONAL = 127


class Arm(enum.IntEnum):
    """CMD_Arm."""

    DISARMED = 0
    ARMED = 1
    ESTOP = 2


class NodeFlag(enum.IntFlag):
    """ROT_Flags."""

    TIMEOUT_ZEROED = 1  # outputs zeroed by timeout since the last arm
    COMMAND_REJECTED = 2  # the last command was refused (CRC, counter or range)


NODE_BOOT, NODE_READY, NODE_ARMED, NODE_TIMEOUT_ZEROED, NODE_FAULT = NodeState
NMT_BOOTUP, NMT_STOPPED, NMT_OPERATIONAL, NMT_PREOPERATIONAL = Nmt
ARM_DISARMED, ARM_ARMED, ARM_ESTOP = Arm
FLAG_TIMEOUT_ZEROED, FLAG_COMMAND_REJECTED = NodeFlag.TIMEOUT_ZEROED, NodeFlag.COMMAND_REJECTED
CONTROLLER_FRAMES = ("SYNC", "CMD", "HB_CONTROLLER", "EMU_RESET")  # sent only by the controller


def frame_rejection(msg: Any) -> str | None:
    """Why a received python-can message is never decoded, or None for an 11-bit classic data frame.

    The protocol uses standard IDs only: an extended, remote, error or CAN FD frame that happens
    to carry one of its IDs is not one of its frames.
    """
    if msg.is_error_frame:
        return "error_frame"
    if msg.is_remote_frame:
        return "remote_frame"
    if msg.is_extended_id:
        return "extended_id"
    if getattr(msg, "is_fd", False):
        return "fd_frame"
    return None


def heartbeat_slot(last_s: float, now_s: float, period_s: float) -> float:
    """The time slot of a heartbeat sent at ``now_s``: on a fixed schedule ``last_s + period_s``.

    "A period after the last one" drifts by up to one cycle per heartbeat; after a gap of more
    than two periods the schedule restarts from ``now_s`` instead of sending a burst.
    """
    return now_s if now_s - last_s > 2 * period_s else last_s + period_s


def node_conformance(node_state: int, flags: int, commanded: Arm | None) -> str | None:
    """Whether the node's reported state fits what it was told (pure); the problem if not.

    Parameters
    ----------
    node_state, flags : int
        ANG_NodeState and ROT_Flags of one measurement.
    commanded : Arm or None
        What the last two commands before its SYNC said (None: they differed, a transition,
        in which either state is right).
    """
    if node_state == NodeState.FAULT:
        return "the I/O node reports state Fault"
    if commanded is Arm.ARMED:
        if node_state != NodeState.ARMED or flags & (NodeFlag.TIMEOUT_ZEROED | NodeFlag.COMMAND_REJECTED):
            return (
                f"the I/O node is {_state_name(node_state)} with flags {_flag_names(flags)} although "
                "commanded Armed: its outputs are not what this controller sends"
            )
    elif commanded is not None and node_state == NodeState.ARMED:
        return (
            "the I/O node reports Armed although this controller commands "
            f"{commanded.name.title()}: another sender of CMD on the bus?"
        )
    return None


def _state_name(state: int) -> str:
    try:
        return NodeState(state).name.title().replace("_", "")
    except ValueError:
        return f"state {state}"


def _flag_names(flags: int) -> str:
    names = [(f.name or "").lower() for f in NodeFlag if flags & f]
    return "+".join(names) if names else "none"


class SignalLayout(NamedTuple):
    """Where a signal sits and how it scales; what the protocol (docs/protocol.md) fixes."""

    start: int  # bit, little-endian (Intel) numbering
    length: int  # bits
    signed: bool
    scale: float | None  # None: 2π / plant.sensing.encoder_counts_per_rev (the encoders)
    needed: float  # the largest magnitude the protocol puts in it (the DBC range must cover it)


def _e2e_header() -> dict[str, SignalLayout]:
    return {"CRC": SignalLayout(0, 8, False, 1.0, 255), "Counter": SignalLayout(8, 4, False, 1.0, 14)}


# frame name → (signal prefix, payload bytes, signals without prefix)
LAYOUT: dict[str, tuple[str, int, dict[str, SignalLayout]]] = {
    "SYNC": ("SYNC", 2, {"Cycle": SignalLayout(0, 16, False, 1.0, 65535)}),
    "CMD": (
        "CMD",
        8,
        {
            **_e2e_header(),
            "Arm": SignalLayout(12, 2, False, 1.0, 2),
            "Cycle": SignalLayout(16, 16, False, 1.0, 65535),
            "VoltageTail": SignalLayout(32, 16, True, 1e-4, 0.0),
            "VoltageMain": SignalLayout(48, 16, True, 1e-4, 0.0),
        },
    ),
    "MEAS_ANGLES": (
        "ANG",
        8,
        {
            **_e2e_header(),
            "NodeState": SignalLayout(12, 4, False, 1.0, 4),
            "Yaw": SignalLayout(16, 24, True, None, 0.0),
            "Pitch": SignalLayout(40, 24, True, None, 0.0),
        },
    ),
    "MEAS_ROTOR": (
        "ROT",
        8,
        {
            **_e2e_header(),
            "Flags": SignalLayout(12, 4, False, 1.0, 3),
            "Cycle": SignalLayout(16, 16, False, 1.0, 65535),
            "OmegaTail": SignalLayout(32, 16, True, 0.05, 0.0),
            "OmegaMain": SignalLayout(48, 16, True, 0.05, 0.0),
        },
    ),
    "HB_CONTROLLER": ("HBC", 3, {**_e2e_header(), "State": SignalLayout(16, 8, False, 1.0, 127)}),
    "HB_IONODE": (
        "HBN",
        4,
        {
            **_e2e_header(),
            "State": SignalLayout(16, 8, False, 1.0, 127),
            "BootCount": SignalLayout(24, 8, False, 1.0, 255),
        },
    ),
    "EMU_RESET": (
        "EMU",
        6,
        {
            "Yaw": SignalLayout(0, 16, True, 1e-4, 0.0),
            "Pitch": SignalLayout(16, 16, True, 1e-4, 0.0),
            "Trial": SignalLayout(32, 15, False, 1.0, 32767),
            "KeepState": SignalLayout(47, 1, False, 1.0, 1),
        },
    ),
    "EMU_RESET_ACK": (
        "EMA",
        6,
        {
            "Yaw": SignalLayout(0, 16, True, 1e-4, 0.0),
            "Pitch": SignalLayout(16, 16, True, 1e-4, 0.0),
            "Trial": SignalLayout(32, 15, False, 1.0, 32767),
            "KeepState": SignalLayout(47, 1, False, 1.0, 1),
        },
    ),
}
OPTIONAL_FRAMES = frozenset({"EMU_RESET_ACK"})  # a DBC without it: EMU_RESET is not acknowledged
REQUIRED = {name: (prefix, list(sigs)) for name, (prefix, _, sigs) in LAYOUT.items()}
NODE_TIMEOUT_CYCLES_RANGE = (1, 10)
PROTOCOL_VERSION = "1.1"  # docs/protocol.md; the DBC's ProtocolVersion attribute (none: a 1.0 DBC)
CMD_MAX_LOST = 2  # 1.1: a node accepts a CMD counter step of 1..1+CMD_MAX_LOST (docs/protocol.md, "Counters")
MAX_DBC_BYTES = 1 << 20
_BO = re.compile(r"^[ \t]*BO_[ \t]+\S+[ \t]+(\S+?)[ \t]*:[ \t]*(\S+)", re.M)
_SG = re.compile(r"^[ \t]*SG_[ \t]+(\S+)[^:\n]*:[ \t]*([^|\s]+)\|([^@\s]+)@", re.M)


def duplicate_frames(messages: list[Any]) -> list[str]:
    """Frames of a whole DBC (cantools Messages, in file order) defined twice or sharing an ID.

    cantools keeps the last of two frames with one name or ID and says so only in its log, so a
    DBC pasted twice, or a frame of another device on the protocol's ID, would load.
    """
    problems: list[str] = []
    names: dict[str, int] = {}
    ids: dict[int, str] = {}
    for msg in messages:
        if msg.name in names:
            problems.append(
                f"frame {msg.name} is defined twice (BO_ {names[msg.name]} and BO_ {msg.frame_id}): keep one definition"
            )
        elif msg.frame_id in ids:
            problems.append(f"frames {ids[msg.frame_id]} and {msg.name} share ID 0x{msg.frame_id:X}")
        names.setdefault(msg.name, msg.frame_id)
        ids.setdefault(msg.frame_id, msg.name)
    return problems


@contextlib.contextmanager
def _quiet(logger: str) -> Iterator[None]:
    """``logger``'s warnings held back while the block runs (the problems are reported instead)."""
    log_ = logging.getLogger(logger)
    level = log_.level
    log_.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log_.setLevel(level)


def dbc_size_problem(text: str) -> str | None:
    """Frame lengths and signal positions a CAN DBC can have, checked before cantools parses it.

    cantools takes minutes over a frame declared 65536 bytes long or a signal at bit 2**32:
    such a file is refused here in microseconds.
    """
    for name, length in _BO.findall(text):
        if length.isdigit() and int(length) > 64:
            return f"frame {name[:40]} is declared {length[:12]} bytes long; CAN frames have at most 64"
    for name, start, length in _SG.findall(text):
        for what, v, hi in (("start bit", start, 511), ("length", length, 64)):
            if v.lstrip("-").isdigit() and not 0 <= int(v) <= hi:
                return f"signal {name[:40]} has {what} {v[:12]}; a CAN signal lies within bits 0..511"
    return None


class DbcExpectations(NamedTuple):
    """What the config needs of the DBC (ranges that must be representable, the cycle time)."""

    counts_per_rev: int | None = None
    voltage_limit_V: float = 0.0
    angle_limits_rad: tuple[float, float] = (0.0, 0.0)  # [yaw, pitch] soft limits
    initial_angles_rad: tuple[float, float] = (0.0, 0.0)
    node_heartbeat_timeout_s: float | None = None

    @classmethod
    def of(cls, cfg) -> DbcExpectations:
        t = cfg.trial
        return cls(
            cfg.plant.sensing.encoder_counts_per_rev,
            cfg.control.actuator.voltage_limit_V,
            (t.yaw_limit_rad, t.pitch_limit_rad),
            tuple(abs(a) for a in t.initial_angles_rad),
            cfg.bus.node_heartbeat_timeout_s,
        )


def _needed(name: str, sig: str, lay: SignalLayout, exp: DbcExpectations) -> float:
    if name == "CMD" and sig.startswith("Voltage"):
        return exp.voltage_limit_V
    if name == "MEAS_ANGLES":
        return exp.angle_limits_rad[0 if sig == "Yaw" else 1]
    if name in ("EMU_RESET", "EMU_RESET_ACK") and sig in ("Yaw", "Pitch"):
        return exp.initial_angles_rad[0 if sig == "Yaw" else 1]
    return lay.needed


def check_signals(name: str, msg: Any, exp: DbcExpectations) -> list[str]:
    """Problems of one frame's signals against :data:`LAYOUT` and the config (pure)."""
    prefix, _, layout = LAYOUT[name]
    problems = []
    found = {s.name: s for s in msg.signals}
    extra = sorted(set(found) - {f"{prefix}_{k}" for k in layout})
    if extra:
        problems.append(f"frame {name} has signal(s) the protocol does not define: {', '.join(extra[:5])}")
    for sig, lay in layout.items():
        s = found.get(f"{prefix}_{sig}")
        if s is None:
            continue  # reported as missing by the caller
        full = f"{prefix}_{sig}"
        scale = (
            lay.scale
            if lay.scale is not None
            else (2 * math.pi / exp.counts_per_rev if exp.counts_per_rev else s.scale)
        )
        got = (s.start, s.length, s.byte_order, bool(s.is_signed))
        want = (lay.start, lay.length, "little_endian", lay.signed)
        if got != want:
            problems.append(
                f"{full} is at bit {s.start}, {s.length} bits, {s.byte_order}, "
                f"{'signed' if s.is_signed else 'unsigned'}; the protocol needs bit {lay.start}, "
                f"{lay.length} bits, little_endian, {'signed' if lay.signed else 'unsigned'}"
            )
            continue
        if not (math.isclose(s.scale, scale, rel_tol=1e-9) and s.offset == 0):
            what = (
                f"2π/{exp.counts_per_rev} (plant.sensing.encoder_counts_per_rev {exp.counts_per_rev})"
                if lay.scale is None
                else f"{scale:g}"
            )
            problems.append(f"{full} scale {s.scale!r} offset {s.offset!r}; the protocol needs scale {what}, offset 0")
            continue
        raw_lo = -(1 << (lay.length - 1)) if lay.signed else 0
        raw_hi = (1 << (lay.length - 1)) - 1 if lay.signed else (1 << lay.length) - 1
        lo, hi = s.minimum, s.maximum
        need = _needed(name, sig, lay, exp)
        if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
            problems.append(f"{full} has no valid [min|max] range; give one, e.g. as in the shipped config/trms.dbc")
        elif lo < raw_lo * scale - 1e-9 or hi > raw_hi * scale + 1e-9:
            problems.append(
                f"{full} range [{lo:g}|{hi:g}] exceeds what {lay.length} bits at scale {scale:g} "
                f"hold [{raw_lo * scale:g}|{raw_hi * scale:g}]"
            )
        elif hi < need - 1e-9 or (lay.signed and lo > -need + 1e-9):
            span = f"±{need:g}" if lay.signed else f"0..{need:g}"
            problems.append(
                f"{full} range [{lo:g}|{hi:g}] does not cover {span}, which "
                f"{'the config' if need != lay.needed else 'the protocol'} needs"
            )
    return problems


@dataclass(frozen=True)
class FrameSpec:
    """One frame as the DBC defines it."""

    name: str
    prefix: str
    frame_id: int
    length: int
    cycle_s: float
    data_id: int | None  # None: not E2E-protected (SYNC)
    message: Any  # cantools Message
    ranges: dict  # signal name without prefix → (min, max)


class Decoded(NamedTuple):
    """A received frame: values keyed by signal name without prefix."""

    name: str
    values: dict
    counter: int
    crc_ok: bool
    in_range: bool


def _read_dbc(p: Path) -> Any:
    """The cantools database of the DBC at ``p``; ConfigError for a missing, oversized or invalid file."""
    import cantools

    if not p.is_file():
        what = "is not a regular file" if p.exists() else "not found"
        raise ConfigError(f"bus.dbc_file: {str(p)!r} {what}; point it at the DBC (the shipped one is config/trms.dbc)")
    try:
        if p.stat().st_size > MAX_DBC_BYTES:
            raise ValueError(f"{p.stat().st_size} bytes; a DBC for this node is a few kB")
        text = p.read_text(encoding="utf-8", errors="strict")
        sizes = dbc_size_problem(text)
        if sizes:
            raise ValueError(sizes)
        with _quiet("cantools"):  # its "Overwriting message" lines: a frame defined twice is a problem below
            return cantools.database.load_string(text, database_format="dbc", strict=True)
    except RecursionError:
        raise ConfigError(f"bus.dbc_file: {str(p)!r} is not a valid DBC: nested too deeply") from None
    except Exception as exc:  # cantools raises several unrelated types for bad files
        raise ConfigError(f"bus.dbc_file: {str(p)!r} is not a valid DBC: {str(exc)[:300]}") from None


def _frame_spec(
    name: str, msg: Any, exp: DbcExpectations, data_ids: dict[int, str], problems: list[str]
) -> FrameSpec | None:
    """Frame ``name`` of the DBC checked against :data:`LAYOUT` and ``exp``; problems appended.

    None when a signal is missing (nothing else of the frame is judged then). ``data_ids``
    collects the E2E data IDs seen so far, so that two frames never share one.
    """
    prefix, length, layout = LAYOUT[name]
    names = {s.name for s in msg.signals}
    missing = [f"{prefix}_{s}" for s in layout if f"{prefix}_{s}" not in names]
    if missing:
        problems.append(f"frame {name} lacks signal(s) {', '.join(missing)}")
        return None
    if msg.is_extended_frame or not 0 <= msg.frame_id <= 0x7FF:
        problems.append(
            f"frame {name} has ID 0x{msg.frame_id:X}{' (extended)' if msg.is_extended_frame else ''}; "
            "the protocol uses 11-bit standard IDs only"
        )
    if getattr(msg, "is_fd", False) or msg.length != length:
        problems.append(
            f"frame {name} is {msg.length} bytes{' (CAN FD)' if getattr(msg, 'is_fd', False) else ''}; "
            f"the protocol needs {length} (classic CAN)"
        )
    problems += check_signals(name, msg, exp)
    data_id = _e2e_data_id(name, msg, "CRC" in layout, data_ids, problems)
    if not msg.cycle_time:
        problems.append(f"frame {name} has no GenMsgCycleTime")
    elif (
        name == "HB_IONODE"
        and exp.node_heartbeat_timeout_s
        and msg.cycle_time / 1000 * 2 > exp.node_heartbeat_timeout_s
    ):
        problems.append(
            f"frame HB_IONODE every {msg.cycle_time} ms: bus.node_heartbeat_timeout_s "
            f"{exp.node_heartbeat_timeout_s:g} s must allow at least two periods"
        )
    ranges = {s.name[len(prefix) + 1 :]: (s.minimum, s.maximum) for s in msg.signals}
    return FrameSpec(name, prefix, msg.frame_id, msg.length, (msg.cycle_time or 0) / 1000.0, data_id, msg, ranges)


def _e2e_data_id(name: str, msg: Any, protected: bool, data_ids: dict[int, str], problems: list[str]) -> int | None:
    """The frame's E2EDataID if it is protected (P01, mode BOTH, unique, 1..65535), else None."""
    attrs = msg.dbc.attributes if msg.dbc else {}
    data_id = attrs["E2EDataID"].value if "E2EDataID" in attrs else None
    if not protected:
        return None
    profile = attrs["E2EProfile"].value if "E2EProfile" in attrs else None
    mode = attrs["E2EDataIDMode"].value if "E2EDataIDMode" in attrs else None
    if (profile, mode) != ("P01", "BOTH"):
        problems.append(
            f"frame {name} declares E2EProfile {profile!r} E2EDataIDMode {mode!r}; this "
            "controller speaks AUTOSAR E2E Profile 1 with data-ID mode BOTH: declare "
            '"P01" and "BOTH" (see docs/protocol.md)'
        )
    if not isinstance(data_id, int) or not 1 <= data_id <= 0xFFFF:
        problems.append(f"frame {name} has a CRC but no E2EDataID in 1..65535 (got {data_id!r})")
    elif data_id in data_ids:
        problems.append(
            f"frames {data_ids[data_id]} and {name} share E2EDataID {data_id}: a frame of one could pass as the other"
        )
    else:
        data_ids[data_id] = name
    return data_id if isinstance(data_id, int) else None


def _protocol_version(db: Any, problems: list[str]) -> str:
    """The DBC's ProtocolVersion ("1.0" when it has none: DBCs before 1.1); a problem for another major version."""
    attrs = db.dbc.attributes if db.dbc else {}
    raw = attrs["ProtocolVersion"].value if "ProtocolVersion" in attrs else "1.0"
    text = str(raw).strip()
    major, _, minor = text.partition(".")
    if not (major.isdigit() and minor.isdigit() and len(text) <= 9):
        problems.append(f"ProtocolVersion {text[:20]!r} is not MAJOR.MINOR; the shipped DBC says {PROTOCOL_VERSION!r}")
        return text[:20]
    ours = PROTOCOL_VERSION.partition(".")[0]
    if int(major) != int(ours):
        problems.append(
            f"ProtocolVersion {text} is not protocol {ours}.x: this trms-rt speaks {PROTOCOL_VERSION} "
            "(docs/protocol.md); use the DBC shipped with it (`trms-rt init DIR` writes one)"
        )
    return f"{int(major)}.{int(minor)}"


def _node_timeout_cycles(db: Any, problems: list[str]) -> int:
    """IONODE's NodeTimeoutCycles (3 when not given); a problem when outside the allowed range."""
    timeout: Any = 3
    for node in db.nodes:
        if node.name == "IONODE" and node.dbc and "NodeTimeoutCycles" in node.dbc.attributes:
            timeout = node.dbc.attributes["NodeTimeoutCycles"].value
    lo, hi = NODE_TIMEOUT_CYCLES_RANGE
    if not isinstance(timeout, int) or not lo <= timeout <= hi:
        problems.append(
            f"NodeTimeoutCycles {timeout!r} of IONODE is outside {lo}..{hi} cycles: the node must "
            "zero its outputs within 100 ms of the last command, and not on every cycle"
        )
    return timeout if isinstance(timeout, int) else 3


class Protocol:
    """All frames of ``config/trms.dbc``, with E2E encode/decode."""

    def __init__(
        self, frames: dict[str, FrameSpec], node_timeout_cycles: int, source: str, version: str = PROTOCOL_VERSION
    ):
        self.frames = frames
        self.version = version  # the DBC's protocol version, "MAJOR.MINOR"
        self.by_id = {f.frame_id: f for f in frames.values()}
        codecs = {name: FrameCodec(f) for name, f in frames.items()}
        self._encoders = {name: c.encode for name, c in codecs.items()}
        self._decoders = {f.frame_id: (f.length, codecs[f.name].decode) for f in frames.values()}
        self.node_timeout_cycles = node_timeout_cycles
        self.source = source

    @classmethod
    def for_config(cls, cfg) -> Protocol:
        """The DBC of ``cfg.bus.dbc_file``, checked against what ``cfg`` needs of it."""
        return cls.load(cfg.bus.dbc_file, expect=DbcExpectations.of(cfg))

    @classmethod
    def load(
        cls, path: str | Path, counts_per_rev: int | None = None, expect: DbcExpectations | None = None
    ) -> Protocol:
        """Read and validate a DBC file.

        Raises
        ------
        ConfigError
            Missing file, syntax error, a missing frame or signal, a signal whose place, length,
            byte order, signedness, scale, offset or range differs from :data:`LAYOUT` or does not
            cover what the config needs, extended or duplicate frame IDs, a protected frame
            without a unique E2EDataID, a node heartbeat too slow for its timeout, or
            NodeTimeoutCycles outside 1..10.
        """
        exp = expect or DbcExpectations(counts_per_rev)
        p = Path(path)
        db = _read_dbc(p)
        frames: dict[str, FrameSpec] = {}
        problems = duplicate_frames(db.messages)
        data_ids: dict[int, str] = {}
        for name in LAYOUT:
            try:
                msg = db.get_message_by_name(name)
            except KeyError:
                if name not in OPTIONAL_FRAMES:
                    problems.append(f"frame {name} is missing")
                continue
            spec = _frame_spec(name, msg, exp, data_ids, problems)
            if spec is not None:
                frames[name] = spec
        timeout = _node_timeout_cycles(db, problems)
        version = _protocol_version(db, problems)
        if problems:
            shown = problems[:20] + ([f"... {len(problems) - 20} more"] if len(problems) > 20 else [])
            raise DbcError(
                f"bus.dbc_file: {str(p)!r}: " + "; ".join(shown) + "; compare with the shipped config/trms.dbc",
                [f"bus.dbc_file {p.name}: {x}" for x in shown],
            )
        return cls(frames, timeout, str(p), version)

    # ------------------------------------------------------------------ encode / decode

    def encode(self, name: str, values: dict, counter: int = 0) -> bytes:
        """Frame payload for ``values`` (signal names without prefix), with counter and CRC.

        Raises
        ------
        ValueError
            A value is non-finite, outside the DBC range or missing: such a frame is never sent.
        """
        return self._encoders[name](values, counter)

    def decode(self, frame_id: int, data: bytes | bytearray) -> Decoded | None:
        """Decode a received frame; None for frame ids this protocol does not know."""
        c = self._decoders.get(frame_id)
        if c is None or len(data) != c[0]:
            return None
        return c[1](data)

    def reference_encode(self, name: str, values: dict, counter: int = 0) -> bytes:
        """:meth:`encode` done by cantools itself: the reference the compiled codec is checked against."""
        f = self.frames[name]
        full = {f"{f.prefix}_{k}": v for k, v in values.items()}
        if f.data_id is not None:
            full[f"{f.prefix}_Counter"] = counter % COUNTER_MODULO
            full[f"{f.prefix}_CRC"] = 0
        data = bytearray(f.message.encode(full, scaling=True, padding=True, strict=False))
        if f.data_id is not None:
            protect(data, f.data_id)
        return bytes(data)

    def reference_decode(self, frame_id: int, data: bytes | bytearray) -> Decoded | None:
        """:meth:`decode` done by cantools itself: the reference the compiled codec is checked against."""
        f = self.by_id.get(frame_id)
        if f is None or len(data) != f.length:
            return None
        raw = f.message.decode(bytes(data), decode_choices=False, scaling=True)
        values = {k[len(f.prefix) + 1 :]: v for k, v in raw.items()}
        if f.data_id is None:
            return Decoded(f.name, values, 0, True, True)
        in_range = all(lo is None or hi is None or lo <= values[k] <= hi for k, (lo, hi) in f.ranges.items())
        return Decoded(f.name, values, int(values["Counter"]), crc_ok(data, f.data_id), in_range)


class _Field(NamedTuple):
    """One signal compiled to bit operations on the payload read as a little-endian integer."""

    name: str  # without prefix
    shift: int
    mask: int
    sign_bit: int  # 0: unsigned
    scale: float
    offset: float
    identity: bool  # scale 1, offset 0: raw integers pass as they are (as cantools does)
    lo: float | None
    hi: float | None


class FrameCodec:
    """One frame of the DBC compiled at load into fixed shifts and masks.

    cantools stays the DBC's reader and the reference (:meth:`Protocol.reference_encode`); at
    load each frame's encoder and decoder are generated as straight-line Python with its
    positions, masks, scales and ranges as constants, doing what cantools'
    ``encode(scaling=True, padding=True)`` and ``decode(scaling=True)`` do for the
    little-endian integer signals :data:`LAYOUT` allows. Raw values round as cantools rounds
    them (Python's ``round``), unused bits are 1 (cantools' padding); a test checks every frame
    kind against cantools on random values. The generated source is built from numbers only
    (signal names are checked identifiers), never from free text of the DBC.
    """

    def __init__(self, spec: FrameSpec):
        self.name = spec.name
        self.length = spec.length
        self.data_id = spec.data_id
        self.fields: tuple[_Field, ...] = tuple(
            _Field(
                s.name[len(spec.prefix) + 1 :],
                s.start,
                (1 << s.length) - 1,
                (1 << (s.length - 1)) if s.is_signed else 0,
                s.scale,
                s.offset,
                s.scale == 1 and s.offset == 0,
                s.minimum,
                s.maximum,
            )
            for s in spec.message.signals
        )
        used = 0
        for fd in self.fields:
            used |= fd.mask << fd.shift
        self.padding = ((1 << (8 * spec.length)) - 1) & ~used
        # the fields a caller gives; the E2E header of a protected frame is the codec's own
        self.sent = tuple(fd for fd in self.fields if not (self.data_id is not None and fd.name in ("CRC", "Counter")))
        namespace = self._compile()
        self.encode: Any = namespace["encode"]
        self.decode: Any = namespace["decode"]

    def _compile(self) -> dict:
        protected = self.data_id is not None
        for fd in self.fields:
            if not fd.name.isidentifier():  # LAYOUT's names; a DBC with others was refused at load
                raise DbcError(f"signal name {fd.name!r} is not one of the protocol's", [])
        consts: dict[str, Any] = {"_protect": protect, "_crc_ok": crc_ok, "_Decoded": Decoded, "_round": round}
        consts["_new"] = tuple.__new__  # Decoded(...) without the NamedTuple's Python-level __new__
        for k, fd in enumerate(self.fields):  # field k's DBC range, for both directions
            consts[f"_lo{k}"], consts[f"_hi{k}"] = fd.lo, fd.hi
        enc = ["def encode(values, counter):", "    try:"]
        word = [repr(self.padding)]
        for k, fd in enumerate(self.fields):
            if fd not in self.sent:
                continue
            enc.append(f"        v{k} = values[{fd.name!r}]")
            enc.append(f"        if not _lo{k} <= v{k} <= _hi{k}: raise ValueError({k})")  # NaN, ±inf fail too
            shifted = f"(v{k} - {fd.offset!r})" if fd.offset else f"v{k}"  # x - 0 is x, -0.0 included
            raw = f"_round(v{k})" if fd.identity else f"_round({shifted} / {fd.scale!r})"
            word.append(f"(({raw} & {fd.mask}) << {fd.shift})")
        enc += [
            "    except (KeyError, TypeError, ValueError) as exc:",
            "        raise _refuse(values, exc) from None",
            f"    word = {' | '.join(word)}",
        ]
        if protected:
            counter_shift = next(fd.shift for fd in self.fields if fd.name == "Counter")
            enc += [
                f"    data = bytearray((word | ((counter % {COUNTER_MODULO}) << {counter_shift})).to_bytes({self.length}, 'little'))",
                "    data[0] = 0",
                f"    _protect(data, {self.data_id})",
                "    return bytes(data)",
            ]
        else:
            enc.append(f"    return word.to_bytes({self.length}, 'little')")
        dec = ["def decode(data):", "    word = int.from_bytes(data, 'little')"]
        checks = []
        for k, fd in enumerate(self.fields):
            dec.append(f"    r{k} = (word >> {fd.shift}) & {fd.mask}")
            if fd.sign_bit:
                dec.append(f"    if r{k} & {fd.sign_bit}: r{k} -= {fd.mask + 1}")
            plus = f" + {fd.offset!r}" if fd.offset else ""  # an int raw times the scale is never -0.0
            dec.append(f"    d{k} = r{k}" if fd.identity else f"    d{k} = r{k} * {fd.scale!r}{plus}")
            checks.append(f"_lo{k} <= d{k} <= _hi{k}")
        values = ", ".join(f"{fd.name!r}: d{k}" for k, fd in enumerate(self.fields))
        dec.append(f"    values = {{{values}}}")
        if protected:
            counter_k = next(k for k, fd in enumerate(self.fields) if fd.name == "Counter")
            dec.append(
                f"    return _new(_Decoded, ({self.name!r}, values, r{counter_k}, _crc_ok(data, {self.data_id}), "
                f"{' and '.join(checks) or 'True'}))"
            )
        else:
            dec.append(f"    return _new(_Decoded, ({self.name!r}, values, 0, True, True))")
        consts["_refuse"] = self._refusal
        exec("\n".join(enc + dec), consts)  # generated from numbers and checked identifiers only
        return consts

    def _refusal(self, values: dict, exc: Exception) -> ValueError:
        """The ValueError for a value that is missing, not a number, non-finite or outside the DBC range."""
        for fd in self.sent:
            v = values.get(fd.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and fd.lo <= v <= fd.hi):  # type: ignore[operator]
                return ValueError(f"{self.name}.{fd.name} = {v!r} outside the DBC range [{fd.lo}, {fd.hi}]; not sent")
        return ValueError(f"{self.name}: {exc!r}; not sent")
