#!/usr/bin/env bash
# Creates and brings up vcan0 with the CAN FD MTU (72). Idempotent. Needs root.
#   ./vcan-setup.sh [IFACE]
set -euo pipefail
iface=${1:-vcan0}
if ip link show "$iface" >/dev/null 2>&1; then
  ip link set "$iface" mtu 72 2>/dev/null || true
  ip link set up "$iface"
  echo "$iface exists and is up (mtu $(cat /sys/class/net/$iface/mtu))"
  exit 0
fi
if ! modprobe vcan 2>/dev/null && [ ! -d /sys/module/vcan ]; then
  cat >&2 <<MSG
vcan-setup: this kernel has no vcan module (modprobe vcan failed), so no SocketCAN interface can be made.
What to do instead:
  - run every component on the UDP multicast bus, which needs no kernel support: --bus udp
    (--bus auto picks it when vcan0 is missing);
  - or test SocketCAN inside a guest kernel: scripts/vcan-tests.sh;
  - or install your distribution's kernel modules package (linux-modules-extra-\$(uname -r) on Ubuntu).
MSG
  exit 1
fi
ip link add dev "$iface" type vcan
ip link set "$iface" mtu 72
ip link set up "$iface"
echo "$iface created and up (CAN FD MTU 72)"
