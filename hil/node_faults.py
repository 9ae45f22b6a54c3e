"""Each fault of the emulated node and the node-check clause it must fail (docs/protocol.md).

Shared by ``tests/hil/test_node_check.py`` (which asserts it) and ``bench/bench_node_check.py``
(which prints the table): a fault kind added to the emulator gets its row here once. The
cycles fall in the check's armed phase (cycles 110-209), or span the whole check.
"""

from __future__ import annotations

NODE_CHECK_FAULTS: dict[str, str] = {  # `trms-rt emulate --fault` → the clause it must fail
    "drop:measurements:150": "sync.answer",
    "delay:angles:150": "sync.answer",
    "duplicate:rotor:150": "sync.pairing",
    "reorder:angles:150": "sync.pairing",
    "corrupt_crc:angles:150": "e2e.crc",
    "stale_counter:rotor:150": "e2e.counter",
    "bad_value:angles:150": "values.range",
    "nan_value:angles:150": "values.range",
    "reboot:angles:150": "boot.stable",
    "silence:measurements:150:5": "sync.answer",
    "deaf:angles:150:10": "state.armed",
    "drop:heartbeat:20:10": "heartbeat.period",
    "reject_next:angles:0:100000": "cmd.reject_crc",  # the valid CMD after each broken one rejected too
    "early_timeout:angles:0:100000": "timeout.zero",  # a command timeout one cycle short (1.1's lower bound)
    "no_boot_latch:angles:0:100000": "boot.latch",  # armed by Armed CMDs alone, fresh from its boot
    "counter_lax:angles:0:100000": "cmd.reject_jump",  # a CMD counter jump of 5 accepted
}
