"""DBC-driven frame codec: the DBC in ``config/`` is the single source of truth.

:class:`Protocol` is built once from a cantools database; encoding and decoding are pure
functions of their inputs. Values are checked against the DBC's ranges in both
directions: out-of-range or non-finite values are never sent, and decoded values outside
the DBC range are reported as invalid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trms_rt.errors import ConfigError
from trms_rt.protocol.e2e import frame_crc

# frame name → (role, required signals without prefix); CRC/Counter are the E2E fields
REQUIRED = {
    "SYNC": ("SYNC", ["Cycle"]),
    "CMD": ("CMD", ["CRC", "Counter", "Arm", "Cycle", "VoltageTail", "VoltageMain"]),
    "MEAS_ANGLES": ("ANG", ["CRC", "Counter", "NodeState", "Yaw", "Pitch"]),
    "MEAS_ROTOR": ("ROT", ["CRC", "Counter", "Flags", "Cycle", "OmegaTail", "OmegaMain"]),
    "HB_CONTROLLER": ("HBC", ["CRC", "Counter", "State"]),
    "HB_IONODE": ("HBN", ["CRC", "Counter", "State", "BootCount"]),
    "EMU_RESET": ("EMU", ["Yaw", "Pitch", "Trial", "KeepState"]),
}

# node states (ANG_NodeState) and CANopen NMT states (heartbeats)
NODE_BOOT, NODE_READY, NODE_ARMED, NODE_TIMEOUT_ZEROED, NODE_FAULT = 0, 1, 2, 3, 4
NMT_BOOTUP, NMT_STOPPED, NMT_OPERATIONAL, NMT_PREOPERATIONAL = 0, 4, 5, 127
ARM_DISARMED, ARM_ARMED, ARM_ESTOP = 0, 1, 2
FLAG_TIMEOUT_ZEROED, FLAG_COMMAND_REJECTED = 1, 2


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


@dataclass(frozen=True)
class Decoded:
    """A received frame: values keyed by signal name without prefix."""

    name: str
    values: dict
    counter: int
    crc_ok: bool
    in_range: bool


class Protocol:
    """All frames of ``config/trms.dbc``, with E2E encode/decode."""

    def __init__(self, frames: dict[str, FrameSpec], node_timeout_cycles: int, source: str):
        self.frames = frames
        self.by_id = {f.frame_id: f for f in frames.values()}
        self.node_timeout_cycles = node_timeout_cycles
        self.source = source

    @classmethod
    def load(cls, path: str | Path, counts_per_rev: int | None = None) -> "Protocol":
        """Read and validate a DBC file.

        Raises
        ------
        ConfigError
            Missing file, syntax error, a missing frame or signal, a protected frame without
            an E2EDataID, or encoder scaling that does not match ``counts_per_rev``.
        """
        import cantools

        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"bus.dbc_file: {str(p)!r} not found; point it at the DBC "
                              "(the shipped one is config/trms.dbc)")
        try:
            db = cantools.database.load_file(str(p), database_format="dbc")
        except Exception as exc:  # cantools raises several unrelated types for bad files
            raise ConfigError(f"bus.dbc_file: {str(p)!r} is not a valid DBC: {exc}") from None
        frames: dict[str, FrameSpec] = {}
        problems: list[str] = []
        for name, (prefix, sigs) in REQUIRED.items():
            try:
                msg = db.get_message_by_name(name)
            except KeyError:
                problems.append(f"frame {name} is missing")
                continue
            names = {s.name for s in msg.signals}
            missing = [f"{prefix}_{s}" for s in sigs if f"{prefix}_{s}" not in names]
            if missing:
                problems.append(f"frame {name} lacks signal(s) {', '.join(missing)}")
                continue
            attrs = msg.dbc.attributes if msg.dbc else {}
            data_id = attrs["E2EDataID"].value if "E2EDataID" in attrs else None
            if "CRC" in sigs and not data_id:
                problems.append(f"frame {name} has a CRC but no E2EDataID attribute")
            if not msg.cycle_time:
                problems.append(f"frame {name} has no GenMsgCycleTime")
            ranges = {s.name[len(prefix) + 1:]: (s.minimum, s.maximum) for s in msg.signals}
            frames[name] = FrameSpec(name, prefix, msg.frame_id, msg.length, (msg.cycle_time or 0) / 1000.0,
                                     data_id if "CRC" in sigs else None, msg, ranges)
        if "MEAS_ANGLES" in frames and counts_per_rev:
            scale = frames["MEAS_ANGLES"].message.get_signal_by_name("ANG_Yaw").scale
            if not math.isclose(scale, 2 * math.pi / counts_per_rev, rel_tol=1e-9):
                problems.append(f"ANG_Yaw scale {scale!r} rad/count does not match "
                                f"plant.sensing.encoder_counts_per_rev {counts_per_rev} "
                                f"(2π/{counts_per_rev} = {2 * math.pi / counts_per_rev!r})")
        timeout = 3
        for node in db.nodes:
            if node.name == "IONODE" and node.dbc and "NodeTimeoutCycles" in node.dbc.attributes:
                timeout = int(node.dbc.attributes["NodeTimeoutCycles"].value)
        if problems:
            raise ConfigError(f"bus.dbc_file: {str(p)!r}: " + "; ".join(problems)
                              + "; compare with the shipped config/trms.dbc")
        return cls(frames, timeout, str(p))

    # ------------------------------------------------------------------ encode / decode

    def encode(self, name: str, values: dict, counter: int = 0) -> bytes:
        """Frame payload for ``values`` (signal names without prefix), with counter and CRC.

        Raises
        ------
        ValueError
            A value is non-finite or outside the DBC range: such a frame is never sent.
        """
        f = self.frames[name]
        full = {}
        for k, v in values.items():
            lo, hi = f.ranges[k]
            if not (isinstance(v, (int, float)) and math.isfinite(v)) or (lo is not None and v < lo) \
                    or (hi is not None and v > hi):
                raise ValueError(f"{name}.{k} = {v!r} outside the DBC range [{lo}, {hi}]; not sent")
            full[f"{f.prefix}_{k}"] = v
        if f.data_id is not None:
            full[f"{f.prefix}_Counter"] = counter & 0x0F
            full[f"{f.prefix}_CRC"] = 0
        data = bytearray(f.message.encode(full, scaling=True, padding=True, strict=False))
        if f.data_id is not None:
            data[0] = frame_crc(f.data_id, data)
        return bytes(data)

    def decode(self, frame_id: int, data: bytes | bytearray) -> Decoded | None:
        """Decode a received frame; None for frame ids this protocol does not know."""
        f = self.by_id.get(frame_id)
        if f is None or len(data) != f.length:
            return None
        raw = f.message.decode(bytes(data), decode_choices=False, scaling=True)
        n = len(f.prefix) + 1
        values = {k[n:]: v for k, v in raw.items()}
        if f.data_id is None:
            return Decoded(f.name, values, 0, True, True)
        crc_ok = data[0] == frame_crc(f.data_id, data)
        in_range = all(lo is None or hi is None or lo <= values[k] <= hi for k, (lo, hi) in f.ranges.items())
        return Decoded(f.name, values, int(values["Counter"]), crc_ok, in_range)
