"""A hostile or careless second party on the bus, run as its own process by the HIL tests.

    python tests/hil/attacker.py --channel ws://127.0.0.1:PORT/ --dbc config/trms.dbc MODE

Modes:
* ``shadow``: after every SYNC, frames that carry MEAS_ANGLES' ID but are not its frames —
  extended-ID, remote, error and FD — with a forged yaw of 3.0 rad, valid CRC and the node's
  next alive counter: whatever reads them as measurements is fooled.
* ``forged-cmd``: once the controller has sent ``--after`` disarmed CMDs, one CMD with Arm=1
  and 2 V on the main rotor, with the controller's next counter and a valid CRC.

Prints JSON lines (``{"event": ..., "time_ns": ...}``, wall clock) and exits after ``--seconds``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import can

from trms_rt.protocol.codec import Arm, Protocol
from trms_rt.protocol.e2e import next_counter


def say(event: str, **fields) -> None:
    print(json.dumps({"event": event, "time_ns": time.time_ns(), **fields}), flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=("shadow", "forged-cmd"))
    ap.add_argument("--channel", required=True)
    ap.add_argument("--interface", default="remote")
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--after", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args(argv)
    proto = Protocol.load(args.dbc)
    ids = {n: f.frame_id for n, f in proto.frames.items()}
    bus = can.Bus(interface=args.interface, channel=args.channel, ignore_config=True)
    say("ready")
    end = time.monotonic() + args.seconds
    node_counter = 0
    disarmed = 0
    sent = 0
    try:
        while time.monotonic() < end:
            msg = bus.recv(0.05)
            if msg is None or msg.is_extended_id:
                continue
            if msg.arbitration_id == ids["MEAS_ANGLES"]:
                node_counter = msg.data[1] & 0x0F
            elif args.mode == "shadow" and msg.arbitration_id == ids["SYNC"]:
                data = proto.encode(
                    "MEAS_ANGLES", {"NodeState": 2, "Yaw": 3.0, "Pitch": 0.0}, next_counter(node_counter)
                )
                aid = ids["MEAS_ANGLES"]
                for kw in (
                    {"is_extended_id": True},
                    {"is_remote_frame": True, "dlc": 8},
                    {"is_error_frame": True},
                    {"is_fd": True},
                ):
                    frame = can.Message(
                        arbitration_id=aid,
                        data=None if kw.get("is_remote_frame") else data,
                        is_extended_id=kw.get("is_extended_id", False),
                        **{k: v for k, v in kw.items() if k != "is_extended_id"},
                    )
                    try:
                        bus.send(frame)
                        sent += 1
                    except (can.CanError, ValueError, OSError):  # a transport that cannot carry this kind
                        pass
            elif args.mode == "forged-cmd" and msg.arbitration_id == ids["CMD"]:
                d = proto.decode(msg.arbitration_id, msg.data)
                if d is not None and d.crc_ok and int(d.values["Arm"]) == Arm.DISARMED:
                    disarmed += 1
                    if disarmed == args.after:
                        data = proto.encode(
                            "CMD",
                            {
                                "Arm": int(Arm.ARMED),
                                "Cycle": int(d.values["Cycle"]),
                                "VoltageTail": 0.0,
                                "VoltageMain": 2.0,
                            },
                            next_counter(d.counter),
                        )
                        bus.send(can.Message(arbitration_id=ids["CMD"], data=data, is_extended_id=False))
                        say("forged_cmd", after_cycle=int(d.values["Cycle"]))
                        sent += 1
    finally:
        say("done", sent=sent)
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
