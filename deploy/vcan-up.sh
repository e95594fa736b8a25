#!/bin/sh
# Brings up virtual CAN interfaces on a Linux host with SocketCAN (idempotent).
# Usage: sudo deploy/vcan-up.sh [vcan0 [vcan1 ...]]      (default: vcan0)
# The three commands it runs per interface:
#   modprobe vcan
#   ip link add dev vcan0 type vcan
#   ip link set up vcan0
set -eu
[ $# -gt 0 ] || set -- vcan0
if [ ! -d /sys/module/vcan ]; then
    modprobe vcan || {
        echo "vcan-up: 'modprobe vcan' failed: this kernel has no vcan module (CONFIG_CAN_VCAN); use the test VM: deploy/vm/run.sh" >&2
        exit 1
    }
fi
for dev in "$@"; do
    if [ ! -d "/sys/class/net/$dev" ]; then
        ip link add dev "$dev" type vcan
    fi
    ip link set up "$dev"
    [ -n "${HIL_VCAN_QUIET:-}" ] || echo "vcan-up: $dev is up"
done
