# shellcheck shell=bash
# Shared settings of the test-VM scripts (sourced, not run). Nothing here
# depends on this machine's paths: everything is derived at run time or
# taken from the environment.

# Cache of the VM assets (kernel unpacked from Debian's package, initramfs).
# Outside the tracked tree on purpose.
HIL_VM_CACHE=${HIL_VM_CACHE:-${XDG_CACHE_HOME:-${HOME:-/tmp}/.cache}/hil-can-vm}
# Debian kernel package to unpack; default: what linux-image-amd64 depends on.
HIL_VM_KERNEL_PKG=${HIL_VM_KERNEL_PKG:-}
# Or a .deb already at hand (no apt needed then).
HIL_VM_KERNEL_DEB=${HIL_VM_KERNEL_DEB:-}
HIL_VM_QEMU=${HIL_VM_QEMU:-qemu-system-x86_64}
# KVM hung in early boot on the CI machine kind: software emulation by default.
HIL_VM_ACCEL=${HIL_VM_ACCEL:-tcg,thread=multi}
# -cpu max: with the default model numpy dies with "Illegal instruction".
HIL_VM_CPU=${HIL_VM_CPU:-max}
HIL_VM_SMP=${HIL_VM_SMP:-2}
HIL_VM_MEM_MB=${HIL_VM_MEM_MB:-2048}
# Hard wall-clock limit of one guest run (boot + command + power-off), seconds.
HIL_VM_TIMEOUT=${HIL_VM_TIMEOUT:-1800}

# Kernel modules the initramfs loads, in this order (their dependencies are
# resolved with modprobe --show-depends, so a newer kernel that splits a module
# still works). virtio + 9p for the root file system, then the CAN stack.
HIL_VM_MODULES=(virtio_ring virtio virtio_pci_legacy_dev virtio_pci_modern_dev
    virtio_pci netfs fscache 9pnet 9pnet_virtio 9p
    can can-raw can-bcm can-gw can-dev vcan)

hilvm_die() {
    echo "hil-vm: error: $*" >&2
    exit 125
}

hilvm_log() {
    echo "hil-vm: $*" >&2
}

# The checkout that holds these scripts (deploy/vm/..).
HIL_VM_SCRIPT_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P)
HIL_REPO_ROOT=$(cd "$HIL_VM_SCRIPT_DIR/../.." && pwd -P)
