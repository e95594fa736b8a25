#!/usr/bin/env bash
# Installs (as root, Debian/Ubuntu) what the test VM needs: qemu, a static
# busybox and cpio for the initramfs, kmod (depmod/modprobe), can-utils for the
# real peers in the guest (candump, canbusload, cansend), iproute2 for vcan.
# The kernel itself is fetched by prepare.sh with `apt-get download`.
set -euo pipefail
PKGS=(qemu-system-x86 busybox-static cpio kmod can-utils iproute2 openssl)  # openssl: test certificates of the Zenoh TLS/ACL tests
SUDO=
if [ "$(id -u)" != 0 ]; then
    command -v sudo >/dev/null || { echo "install-deps: need root (or sudo) for apt-get" >&2; exit 1; }
    SUDO=sudo
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q
$SUDO apt-get install -y -q --no-install-recommends "${PKGS[@]}"
