"""The C stall witness (``bench/stall_witness.c``) as a separate process beside a bench.

One SCHED_FIFO 95 thread per CPU, waking every ``interval_us`` on an absolute deadline as
cyclictest does, writes down every wake ``threshold_us`` or more late and every rise of the
host's steal time. It runs in its own process, so it takes no GIL from the Python thread a
bench measures (a witness thread inside that process did, and at 1 kHz it made the loop's
wakes late by itself). A late cycle with a witness stall beside it was the machine's.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

from _tree import ROOT

INTERVAL_US, THRESHOLD_US = 2000, 1000


class Witness:
    """``w = Witness(seconds).start()`` … ``w.stop()`` (or ``with``); then ``w.late`` (cpu, monotonic ns,
    µs late) and ``w.steal``."""

    def __init__(self, seconds: float, interval_us: int = INTERVAL_US, threshold_us: int = THRESHOLD_US) -> None:
        self.seconds, self.interval_us, self.threshold_us = seconds, interval_us, threshold_us
        self.late: list[tuple[int, int, int]] = []
        self.steal: list[tuple[int, int]] = []
        self.per_cpu: list[tuple[int, ...]] = []  # (cpu, wakes, max µs, p99 µs) from its summary lines
        self.available = shutil.which("gcc") is not None
        self._proc: subprocess.Popen | None = None
        self._dir = Path(tempfile.mkdtemp(prefix="trms-witness-"))

    def __enter__(self) -> Witness:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> Witness:
        """Compile and start the witness (without gcc: say so, and record nothing)."""
        if not self.available:
            print("stall witness: gcc not found (apt-get install gcc); running without it")
            return self
        exe = self._dir / "stall_witness"
        subprocess.run(["gcc", "-O2", "-pthread", "-o", str(exe), str(ROOT / "bench" / "stall_witness.c")], check=True)
        self._out = (self._dir / "witness.txt").open("w")
        self._proc = subprocess.Popen(
            [str(exe), str(self.seconds), str(self.interval_us), str(self.threshold_us)], stdout=self._out
        )
        return self

    def stop(self) -> None:
        """Stop the witness and read what it wrote down."""
        if self._proc is None:
            return
        self._proc.send_signal(signal.SIGINT)
        self._proc.wait(10)
        self._out.close()
        for line in (self._dir / "witness.txt").read_text().splitlines():
            f = line.split()
            if f and f[0] == "late":
                self.late.append((int(f[1]), int(f[2]), int(f[3])))
            elif f and f[0] == "steal":
                self.steal.append((int(f[1]), int(f[2])))
            elif f and f[0] == "summary":
                self.per_cpu.append(tuple(int(x) for x in f[1:]))

    def stalls_s(self) -> list[tuple[float, float]]:
        """Each late wake as (start, end) in monotonic seconds: the span the CPU was not given back."""
        return [((t - lat * 1000) / 1e9, t / 1e9) for _, t, lat in self.late]

    def summary(self) -> str:
        """One line: late wakes, steal, and each CPU's wake count, p99 and max."""
        if not self.available:
            return "no witness (gcc missing)"
        cpus = "; ".join(f"cpu{c}: {n} wakes, p99 {p:.0f} µs, max {m / 1000:.1f} ms" for c, n, m, p in self.per_cpu)
        return (
            f"stall witness (C, SCHED_FIFO 95, every {self.interval_us} µs): {len(self.late)} wakes ≥ "
            f"{self.threshold_us / 1000:g} ms late, {sum(d for _, d in self.steal)} steal ticks in "
            f"{len(self.steal)} bursts; {cpus or 'no summary (stopped early)'}"
        )
