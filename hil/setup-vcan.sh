#!/usr/bin/env bash
# Create the virtual CAN interface vcan0 (lab PC or a CI host whose kernel has vcan).
# Usage: sudo hil/setup-vcan.sh [NAME]      (default NAME = vcan0)
# The HIL tests then also run over SocketCAN:  python -m pytest tests/hil
set -euo pipefail
name="${1:-vcan0}"
if ! modprobe vcan 2>/dev/null; then
  echo "setup-vcan: cannot load the vcan kernel module (is this a container, or a kernel without CONFIG_CAN_VCAN?)" >&2
  exit 1
fi
if ! ip link show "$name" >/dev/null 2>&1; then
  ip link add dev "$name" type vcan
fi
ip link set up "$name"
ip -details link show "$name"
