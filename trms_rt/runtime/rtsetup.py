"""Real-time setup of the control thread: each step optional, each reported, none fatal.

Order matters: helper threads (log writer, control socket) are started before
:func:`prepare_realtime`, so they keep SCHED_OTHER; only the calling (control) thread gets
SCHED_FIFO; a thread the control thread starts later calls :func:`step_aside` first. Where a
step is not permitted (CI, no LimitRTPRIO / LimitMEMLOCK), it warns and
the loop runs without it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
import struct
import sys
from dataclasses import dataclass, field
from typing import IO

from trms_rt.config import LoopConfig

_PR_SET_TIMERSLACK = 29
_MCL_CURRENT, _MCL_FUTURE = 1, 2


@dataclass
class RealtimeReport:
    """What each step did: ``(step, ok, detail)``; and what must be undone at exit."""

    steps: list[tuple[str, bool, str]] = field(default_factory=list)
    dma_latency_fd: IO[bytes] | None = None

    def add(self, step: str, ok: bool, detail: str) -> None:
        self.steps.append((step, ok, detail))

    def lines(self) -> list[str]:
        return [f"{'ok  ' if ok else 'WARN'} {step}: {detail}" for step, ok, detail in self.steps]

    def as_dict(self) -> dict:
        return {step: {"ok": ok, "detail": detail} for step, ok, detail in self.steps}

    def log_to(self, logger: logging.Logger, refused_only: bool = False) -> None:
        """Each step on ``logger``: a refused one as a warning, the rest as info (``refused_only``: not at all)."""
        for line in self.lines():
            if line.startswith("WARN"):
                logger.warning("trms-rt: real-time setup: %s", line)
            elif not refused_only:
                logger.info("trms-rt: real-time setup: %s", line)

    def release(self) -> None:
        if self.dma_latency_fd is not None:
            self.dma_latency_fd.close()  # closing the file drops the latency request
            self.dma_latency_fd = None


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _pin(cpu: int, rep: RealtimeReport) -> None:
    """The calling thread onto ``cpu`` alone, every other thread of the process off it.

    Threads started later inherit their creator's CPUs: the helpers started before (log
    writer, control socket, live view and the threads of its server) keep the other CPUs, so
    their work, and the interrupts and context switches it brings, stay off the loop's CPU.
    """
    import threading

    allowed = os.sched_getaffinity(0)
    if cpu not in allowed:
        rep.add(
            "cpu_affinity",
            False,
            f"loop.cpu {cpu} is not one of this process's CPUs {sorted(allowed)}; set loop.cpu to one of them (or -1)",
        )
        return
    others = allowed - {cpu} or allowed  # one CPU only: everything shares it
    me = threading.get_native_id()
    moved = 0
    try:
        tasks = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tasks = []
    for tid in tasks:
        if tid == me:
            continue
        try:
            os.sched_setaffinity(tid, others)
            moved += 1
        except OSError:
            pass  # a thread that ended meanwhile
    os.sched_setaffinity(0, {cpu})  # 0 = the calling thread (Linux)
    rep.add("cpu_affinity", True, f"control thread on CPU {cpu}; {moved} other thread(s) on CPUs {sorted(others)}")


def prepare_realtime(cfg: LoopConfig) -> RealtimeReport:
    """Apply the configured real-time steps to the calling thread and process.

    Returns
    -------
    RealtimeReport
        One entry per step with whether it worked and why not.
    """
    rep = RealtimeReport()
    sys.setswitchinterval(cfg.gil_switch_interval_s)
    rep.add("gil_switch_interval", True, f"{cfg.gil_switch_interval_s * 1e6:g} µs")
    libc = _libc()
    if cfg.timer_slack_ns:
        if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(cfg.timer_slack_ns), 0, 0, 0) == 0:
            rep.add("timer_slack", True, f"{cfg.timer_slack_ns} ns")
        else:
            rep.add("timer_slack", False, os.strerror(ctypes.get_errno()))
    if cfg.lock_memory:
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            rep.add("mlockall", True, "current and future pages locked")
        else:
            err = ctypes.get_errno()
            rep.add(
                "mlockall",
                False,
                f"{os.strerror(err)}: raise LimitMEMLOCK (systemd) or ulimit -l; "
                "MALLOC_ARENA_MAX=1 keeps the locked size small",
            )
    if cfg.cpu_dma_latency_us >= 0:
        try:
            fd = open("/dev/cpu_dma_latency", "wb", buffering=0)
            fd.write(struct.pack("i", cfg.cpu_dma_latency_us))
            rep.dma_latency_fd = fd
            rep.add("cpu_dma_latency", True, f"held at {cfg.cpu_dma_latency_us} µs while running")
        except OSError as exc:
            rep.add("cpu_dma_latency", False, f"{exc.strerror}: needs write access to /dev/cpu_dma_latency")
    if cfg.cpu >= 0:
        _pin(cfg.cpu, rep)
    if cfg.sched_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.sched_priority))
            rep.add("sched_fifo", True, f"priority {cfg.sched_priority} for the control thread")
        except (OSError, AttributeError) as exc:
            rep.add(
                "sched_fifo",
                False,
                f"{getattr(exc, 'strerror', exc)}: needs LimitRTPRIO={cfg.sched_priority} "
                "(systemd) or CAP_SYS_NICE; running SCHED_OTHER",
            )
    gc.collect()
    gc.freeze()  # start-up objects move to a permanent generation: later collections are short
    rep.add("gc_freeze", True, f"{gc.get_freeze_count()} objects frozen")
    return rep


def step_aside(loop_cpu: int) -> None:
    """The calling thread (Linux: each thread has its own policy) below the loop and off its CPU.

    A thread started by the SCHED_FIFO control thread inherits its policy, priority and CPU, and
    so do the processes it starts: a worker importing numpy at priority 80 on both CPUs starved
    the hub and the node for half a second (a heartbeat fault). Threads and processes it starts
    from here inherit SCHED_OTHER, nice 10 and the other CPUs.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, 10)  # 0 = the calling thread on Linux
    except (AttributeError, OSError):
        pass
    cpus = set(range(os.cpu_count() or 1))
    others = cpus - {loop_cpu} if loop_cpu >= 0 and len(cpus) > 1 else cpus
    try:
        os.sched_setaffinity(0, others)
    except (AttributeError, OSError):
        pass
