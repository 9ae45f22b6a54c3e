"""The emulated node's extra: the trial reset (EMU_RESET → EMU_RESET_ACK), added to a CanBackend.

A real node has no such frame: the rig starts each trial wherever it is. ``trms-rt emulate``
resets its simulated rig to the start pose on EMU_RESET and acknowledges it, so that a trial's
first SYNC measures the reset pose (docs/protocol.md, "Trials and EMU_RESET"). This capability is
a separate object so that :class:`~trms_rt.backends.can_bus.CanBackend` itself speaks only the
node protocol; the commands that may face the emulator add it (:func:`can_node_backend`).
"""

from __future__ import annotations

import logging
import time

from trms_rt.backends.can_bus import CanBackend
from trms_rt.config import Config

log = logging.getLogger(__name__)


class EmulatorReset:
    """EMU_RESET before each trial, and the wait for its acknowledgement.

    A node that does not acknowledge within ``bus.reset_ack_timeout_s`` (a real node, or an
    emulator built from a DBC without EMU_RESET_ACK) is warned about once and not waited for
    again; its trials go on as a rig's.

    Attributes
    ----------
    acked : bool or None
        None: not known yet; True: the node acknowledges; False: it does not (not waited for).
    ack_s : float or None
        EMU_RESET → its acknowledgement in the last trial, s.
    """

    def __init__(self) -> None:
        self.acked: bool | None = None
        self.ack_s: float | None = None

    def begin_trial(self, backend: CanBackend, pose_rad: tuple[float, float] | None, trial: int) -> None:
        """Send EMU_RESET for ``trial`` (``pose_rad`` None: keep the rig's state) and await its ACK."""
        keep = pose_rad is None
        yaw, pitch = pose_rad if pose_rad is not None else (0.0, 0.0)
        backend.send_frame("EMU_RESET", {"Yaw": yaw, "Pitch": pitch, "Trial": trial & 0x7FFF, "KeepState": int(keep)})
        self._await_ack(backend, trial & 0x7FFF)

    def _await_ack(self, backend: CanBackend, trial: int) -> None:
        """Frames meanwhile are handled as usual; measurements of the previous trial are dropped (counted)."""
        timeout = backend.cfg.bus.reset_ack_timeout_s
        if "EMU_RESET_ACK" not in backend.proto.frames or not timeout or self.acked is False:
            return
        t0 = time.monotonic()
        while (left := t0 + timeout - time.monotonic()) > 0 and backend.fault is None:
            d = backend.receive_other(min(left, 0.05))
            if d is None or d.name == "HB_IONODE":
                continue
            if d.name == "EMU_RESET_ACK" and int(d.values["Trial"]) == trial:
                self.acked = True
                self.ack_s = time.monotonic() - t0
                return
            backend.count(f"{d.name}:before_reset_ack")
        if backend.fault is None:
            backend.count("reset_not_acknowledged")
            if self.acked is None:
                log.warning(
                    "the node did not acknowledge EMU_RESET within %g s (bus.reset_ack_timeout_s): a real "
                    "node ignores it; trials go on without waiting for it",
                    timeout,
                )
                self.acked = False


def can_node_backend(cfg: Config, lockstep: bool | None = None, **kwargs) -> CanBackend:
    """A CanBackend for whatever node is on the bus: the rig's, or ``trms-rt emulate`` (its reset added)."""
    return CanBackend(cfg, lockstep, trial_reset=EmulatorReset(), **kwargs)
