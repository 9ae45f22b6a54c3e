"""node-check against the emulated node: every ``--fault`` mode once, then N conforming runs.

For each fault kind of the emulator (``emulator.faults[].kind``), the hub and the emulated node
are started with that fault and ``trms-rt node-check --json`` runs against them as its own
process; the table gives its exit code and the clauses that failed, and whether the clause the
fault is meant to break is among them. Then ``--runs`` conforming runs (no fault) in the node's
``--mode`` (realtime by default: the emulator at ``emulator.sched_priority``, the check at the
loop's real-time setup), which must all exit 0. Without root the real-time steps are refused with
a warning and the count says what that costs.

    python bench/bench_node_check.py [--runs 10] [--mode realtime|lockstep]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time

import _tree  # noqa: F401  (this checkout's trms_rt first)

from hil.node_faults import NODE_CHECK_FAULTS
from trms_rt.config import load_config
from trms_rt.emulator.launcher import child_env, hil_session


def node_check(cfg, paths: list[str], faults: list[str], mode: str) -> tuple[int, list[dict], float]:
    """One node-check process against a fresh hub and node; (exit code, clause rows, seconds)."""
    run_cfg = dataclasses.replace(cfg, emulator=dataclasses.replace(cfg.emulator, mode=mode))
    with hil_session(run_cfg, paths, faults=faults) as live:
        time.sleep(0.5)  # the node's first heartbeats are out
        cmd = [sys.executable, "-m", "trms_rt", "node-check", "--json"]
        for p in paths:
            cmd += ["-c", p]
        cmd += ["--interface", "remote", "--channel", live.bus.channel]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=child_env())
        rows = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
        return proc.returncode, rows, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", action="append")
    ap.add_argument("--runs", type=int, default=10, help="conforming runs (default 10)")
    ap.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime", help="of the conforming runs")
    args = ap.parse_args()
    paths = args.config or ["config/trms.yaml"]
    cfg = load_config(paths)
    print("command:", " ".join(["python", *sys.argv]))
    print("| fault | exit | failed clauses | meant to fail |")
    print("|---|---|---|---|")
    missed = 0
    for fault, clause in NODE_CHECK_FAULTS.items():
        code, rows, _ = node_check(cfg, paths, [fault], "lockstep")
        failed = sorted(r["clause"] for r in rows if r["verdict"] == "FAIL")
        hit = code == 1 and clause in failed
        missed += not hit
        print(f"| `{fault}` | {code} | {', '.join(failed) or '-'} | `{clause}` {'caught' if hit else 'MISSED'} |")
    bad = []
    for k in range(args.runs):
        code, rows, wall = node_check(cfg, paths, [], args.mode)
        failed = sorted(r["clause"] for r in rows if r["verdict"] == "FAIL")
        if code != 0:
            bad.append((k + 1, code, failed))
        print(f"conforming run {k + 1} ({args.mode}): exit {code} in {wall:.1f} s {failed or ''}", flush=True)
    print(
        f"faults caught: {len(NODE_CHECK_FAULTS) - missed}/{len(NODE_CHECK_FAULTS)}; conforming runs failing: {len(bad)}/{args.runs}"
    )
    if missed or bad:
        sys.exit(1)


if __name__ == "__main__":
    main()
