#!/usr/bin/env bash
# Prepares the test-VM assets once into $HIL_VM_CACHE (default
# ${XDG_CACHE_HOME:-$HOME/.cache}/hil-can-vm), outside the tracked tree:
#   - a stock Debian kernel package, fetched with `apt-get download` and
#     unpacked with `dpkg -x` (not installed);
#   - a busybox initramfs that loads virtio, 9p and the CAN modules and then
#     switch_roots into the host's own `/` shared over virtio-9p.
# Idempotent and safe to run concurrently (flock). Prints the cache folder.
# Exit status 125 with a clear message when a tool or the kernel can't be had.
set -euo pipefail
# shellcheck source=common.sh
. "$(dirname "$0")/common.sh"

need_tool() {  # need_tool TOOL PACKAGE
    command -v "$1" >/dev/null 2>&1 ||
        hilvm_die "'$1' not found: install Debian package '$2' (all of them: sudo deploy/vm/install-deps.sh)"
}

need_tool "$HIL_VM_QEMU" qemu-system-x86
need_tool cpio cpio
need_tool depmod kmod
need_tool modprobe kmod
need_tool dpkg dpkg
need_tool flock util-linux
need_tool gzip gzip

BUSYBOX=${HIL_VM_BUSYBOX:-}
if [ -z "$BUSYBOX" ]; then
    for candidate in /bin/busybox /usr/bin/busybox "$(command -v busybox 2>/dev/null || true)"; do
        [ -n "$candidate" ] && [ -x "$candidate" ] && { BUSYBOX=$candidate; break; }
    done
fi
[ -n "$BUSYBOX" ] || hilvm_die "busybox not found: install Debian package 'busybox-static'"
if ldd "$BUSYBOX" >/dev/null 2>&1; then
    hilvm_die "$BUSYBOX is dynamically linked; the initramfs needs a static one: install 'busybox-static'"
fi

mkdir -p "$HIL_VM_CACHE"
exec 9>"$HIL_VM_CACHE/.lock"
flock 9

# ---- kernel package -------------------------------------------------------
if [ -n "$HIL_VM_KERNEL_DEB" ]; then
    [ -f "$HIL_VM_KERNEL_DEB" ] || hilvm_die "HIL_VM_KERNEL_DEB=$HIL_VM_KERNEL_DEB does not exist"
    DEB=$HIL_VM_KERNEL_DEB
    PKG=$(dpkg-deb -f "$DEB" Package)
else
    PKG=$HIL_VM_KERNEL_PKG
    if [ -z "$PKG" ]; then
        if [ -f "$HIL_VM_CACHE/kernel-package" ]; then
            PKG=$(cat "$HIL_VM_CACHE/kernel-package")   # keep what was fetched before
        else
            command -v apt-cache >/dev/null ||
                hilvm_die "no apt-cache: set HIL_VM_KERNEL_DEB to a Debian linux-image-*-amd64 .deb"
            PKG=$(apt-cache depends linux-image-amd64 2>/dev/null |
                  sed -n 's/^ *Depends: \(linux-image-[0-9][^ ]*-amd64\)$/\1/p' | head -1)
            [ -n "$PKG" ] || hilvm_die "cannot resolve the kernel package behind linux-image-amd64 (no apt lists? run 'apt-get update'), or set HIL_VM_KERNEL_PKG=linux-image-<version>-amd64"
        fi
    fi
    DEB=$(ls "$HIL_VM_CACHE"/debs/"${PKG}"_*.deb 2>/dev/null | head -1 || true)
    if [ -z "$DEB" ]; then
        command -v apt-get >/dev/null || hilvm_die "no apt-get to download $PKG: set HIL_VM_KERNEL_DEB"
        mkdir -p "$HIL_VM_CACHE/debs"
        hilvm_log "downloading $PKG (apt-get download) ..."
        # apt drops privileges to _apt for downloads; a folder it can write avoids a warning
        (cd "$HIL_VM_CACHE/debs" && apt-get download -q "$PKG" 2>&1 | grep -v 'unsandboxed' >&2) ||
            hilvm_die "apt-get download $PKG failed (run 'apt-get update' first, or set HIL_VM_KERNEL_PKG / HIL_VM_KERNEL_DEB)"
        DEB=$(ls "$HIL_VM_CACHE"/debs/"${PKG}"_*.deb 2>/dev/null | head -1 || true)
        [ -n "$DEB" ] || hilvm_die "apt-get download $PKG produced no .deb"
    fi
fi
echo "$PKG" > "$HIL_VM_CACHE/kernel-package"

KROOT=$HIL_VM_CACHE/kernel/$PKG
if [ ! -f "$KROOT/.unpacked" ]; then
    hilvm_log "unpacking $(basename "$DEB") ..."
    rm -rf "$KROOT" && mkdir -p "$KROOT"
    dpkg -x "$DEB" "$KROOT" || hilvm_die "dpkg -x $DEB failed"
    touch "$KROOT/.unpacked"
fi
KVER=$(ls "$KROOT/lib/modules" | head -1)
[ -n "$KVER" ] || hilvm_die "no lib/modules/<version> in $DEB"
VMLINUZ=$KROOT/boot/vmlinuz-$KVER
[ -f "$VMLINUZ" ] || hilvm_die "no boot/vmlinuz-$KVER in $DEB"
if [ ! -f "$KROOT/lib/modules/$KVER/modules.dep" ]; then
    depmod -b "$KROOT" "$KVER" || hilvm_die "depmod failed on $KROOT"
fi

# ---- initramfs ------------------------------------------------------------
INIT_SRC=$HIL_VM_SCRIPT_DIR/initramfs-init.sh
STAMP=$( { echo "$KVER ${HIL_VM_MODULES[*]}"; cat "$INIT_SRC"; sha256sum "$BUSYBOX"; } |
         sha256sum | cut -c1-16)
INITRD=$HIL_VM_CACHE/initrd-$KVER-$STAMP.cpio.gz
if [ ! -f "$INITRD" ]; then
    hilvm_log "building initramfs for $KVER ..."
    WORK=$(mktemp -d "$HIL_VM_CACHE/initrd-build.XXXXXX")
    trap 'rm -rf "$WORK"' EXIT
    mkdir -p "$WORK"/{bin,sbin,proc,sys,dev,newroot,lib/modules/"$KVER"}
    cp "$BUSYBOX" "$WORK/bin/busybox"
    cp "$INIT_SRC" "$WORK/init" && chmod 755 "$WORK/init"
    : > "$WORK/modules.order"
    for mod in "${HIL_VM_MODULES[@]}"; do
        # insmod lines of the module and its dependencies, in load order
        deps=$(modprobe -d "$KROOT" -S "$KVER" --show-depends "$mod" 2>&1) ||
            hilvm_die "kernel $KVER has no module '$mod': $deps"
        while read -r kind path _; do
            [ "$kind" = insmod ] || continue        # "builtin X" needs nothing
            rel=${path#"$KROOT"/lib/modules/"$KVER"/}
            grep -qxF "$rel" "$WORK/modules.order" && continue
            mkdir -p "$WORK/lib/modules/$KVER/$(dirname "$rel")"
            cp "$path" "$WORK/lib/modules/$KVER/$rel"
            echo "$rel" >> "$WORK/modules.order"
        done <<< "$deps"
    done
    (cd "$WORK" && find . -mindepth 1 | LC_ALL=C sort | cpio --quiet -o -H newc -R 0:0) |
        gzip -1 > "$INITRD.tmp"
    mv "$INITRD.tmp" "$INITRD"
fi

# What run.sh boots.
{
    echo "HIL_VM_KVER=$KVER"
    echo "HIL_VM_VMLINUZ=$VMLINUZ"
    echo "HIL_VM_INITRD=$INITRD"
    echo "HIL_VM_MODULES_DIR=$KROOT/lib/modules"
} > "$HIL_VM_CACHE/assets.env.tmp"
mv "$HIL_VM_CACHE/assets.env.tmp" "$HIL_VM_CACHE/assets.env"
echo "$HIL_VM_CACHE"
