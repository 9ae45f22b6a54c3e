#!/usr/bin/env bash
# Real SocketCAN for the HIL tests: boot a Linux guest over this machine's filesystem
# (virtme-ng + qemu, software emulation: no KVM needed), create vcan0 in it, and run the
# socketcan variants of a chosen set of HIL tests there. CI runs this after the main tests.
#
#   hil/vm-socketcan.sh [PYTEST -k EXPRESSION]
#
# Installs what it needs (apt: qemu-system-x86, linux-image-amd64, busybox-static; pip:
# virtme-ng), skipping what is present. Skips (exit 0, with the reason) only where those
# cannot be installed. Exit code: pytest's inside the guest.
set -uo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)
py=$(python -c 'import sys; print(sys.executable)')
case "$repo" in
  /tmp/*|/var/tmp/*)  # the guest mounts its own tmpfs there: it would not see this checkout
    echo "vm-socketcan: the checkout $repo is under /tmp or /var/tmp, which the guest replaces with its own tmpfs;" \
      "clone it elsewhere (e.g. under \$HOME or /work) and run again" >&2
    exit 2 ;;
esac
say() { printf 'vm-socketcan: %s\n' "$*"; }

if ! command -v qemu-system-x86_64 >/dev/null || ! ls /boot/vmlinuz-* >/dev/null 2>&1 || ! command -v busybox >/dev/null; then
  say "installing qemu-system-x86 linux-image-amd64 busybox-static (apt)"
  if ! { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
         qemu-system-x86 linux-image-amd64 busybox-static; } >/tmp/vm-socketcan-apt.log 2>&1; then
    say "SKIPPED: qemu or the kernel package cannot be installed here (apt-get failed; /tmp/vm-socketcan-apt.log)"
    exit 0
  fi
fi
# this interpreter's scripts directory first on PATH: a fresh pip install of virtme-ng lands
# there (vng, and the virtme-run it calls), and a version manager's shims (pyenv) for them only
# appear after a rehash nobody ran
PATH="$("$py" -c 'import sysconfig; print(sysconfig.get_path("scripts"))'):$PATH"
export PATH
if ! command -v vng >/dev/null; then
  say "installing virtme-ng (pip)"
  "$py" -m pip install --quiet --disable-pip-version-check virtme-ng >/tmp/vm-socketcan-pip.log 2>&1 || {
    say "SKIPPED: virtme-ng cannot be installed (/tmp/vm-socketcan-pip.log)"; exit 0; }
  hash -r
  command -v vng >/dev/null || { say "FAILED: virtme-ng installed, but vng is not on PATH ($PATH)"; exit 3; }
fi
kernel=$(ls /boot/vmlinuz-* | sort -V | tail -n 1)
# lockstep rows (correctness); the real-time rows stay on the loopback transport: at ~30x slower
# the guest cannot hold 100 Hz, so a real-time controller there faults before it arms.
# One row per path through the kernel: opening a bus nobody answers (lockstep and node-check), a
# capture by python-can's logger, frame kinds only a kernel filters (RTR, error, FD), every fault
# class in one lockstep run, and the node check's every clause. The other fault-matrix and
# node-check rows run the same code over the same bus calls; they run on the loopback transport
# in the main tests (a row costs 60-200 s here, and CI has 30 minutes).
select=${1:-"socketcan and (no_node or capture or classified_and_never or other_kinds or every_clause_passes)"}
# the guest sees this machine's filesystem read-only but for --rwdir, and its /tmp is its own tmpfs:
# its results and caches go to a directory outside the checkout that both see
out=$(mktemp -d /var/tmp/trms-rt-vm-socketcan.XXXXXX)
say "booting $(basename "$kernel") under qemu (no KVM), tests: $select"
start=$(date +%s)
# TRMS_RT_SLOW scales the tests' waits: the guest runs ~30x slower than this machine
vng --run "$kernel" --disable-kvm --memory 4G --cpus 2 --rwdir "$out" --exec \
  "cd '$repo' && modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0 && \
   export TRMS_RT_SLOW=4 PYTHONDONTWRITEBYTECODE=1 XDG_CACHE_HOME='$out/xdg'; \
   '$py' -m pytest -q -o cache_dir='$out/cache' -o addopts='' -rfEs --durations=0 tests/hil -k '$select'; rc=\$?; \
   if [ \$rc = 1 ]; then echo 'vm-socketcan: rerunning the failed tests once (timing under emulation)'; \
     '$py' -m pytest -q -o cache_dir='$out/cache' -o addopts='' -rfEs tests/hil -k '$select' --lf; rc=\$?; fi; \
   echo \$rc > '$out/rc'" 2>&1 | grep -v "^\[ *[0-9.]*\]"
if ! rc=$(cat "$out/rc" 2>/dev/null); then
  rc=3
  say "FAILED: the guest never reported pytest's exit code: it did not boot or did not reach the tests (see the output above)"
fi
say "guest pytest exit $rc after $(( $(date +%s) - start )) s"
exit "$rc"
