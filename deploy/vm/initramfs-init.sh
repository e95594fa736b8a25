#!/bin/busybox sh
# /init of the test-VM initramfs (copied there by prepare.sh).
# Loads virtio + 9p + the CAN modules, mounts the host's `/` (virtio-9p tag
# "hostroot", page cache on: cache=loose, as the host's files do not change
# under a test run; hilvm.cache=none on the command line turns it off) as the
# new root and the run folder (tag "hilrun", uncached) at its own path,
# moves /proc /sys /dev into it and switch_roots to RUN_DIR/guest.sh
# (RUN_DIR from the kernel command line: hilvm.run=...).
# Any failure powers the guest off at once; run.sh then reports that no exit
# status was written (and shows this console log).
/bin/busybox mkdir -p /sbin /usr/bin /usr/sbin
/bin/busybox --install -s
export PATH=/bin:/sbin:/usr/bin:/usr/sbin

fail() {
    echo "hil-vm initramfs: FAILED: $*"
    echo o > /proc/sysrq-trigger
    sleep 10
}

mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev

KVER=$(uname -r)
while read -r rel; do
    insmod "/lib/modules/$KVER/$rel" || fail "insmod $rel"
done < /modules.order

RUN_DIR=
MSIZE=262144
CACHE=,cache=loose
for arg in $(cat /proc/cmdline); do
    case "$arg" in
        hilvm.run=*) RUN_DIR=${arg#hilvm.run=} ;;
        hilvm.msize=*) MSIZE=${arg#hilvm.msize=} ;;
        hilvm.cache=*) CACHE=,cache=${arg#hilvm.cache=} ;;
    esac
done
[ -n "$RUN_DIR" ] || fail "no hilvm.run=DIR on the kernel command line"

mount -t 9p -o trans=virtio,version=9p2000.L,msize="$MSIZE""$CACHE" hostroot /newroot ||
    fail "mount of the 9p host root"
# The run folder (command, its output, exit status) is its own export without
# caching, so the host sees the output as it is written.
mount -t 9p -o trans=virtio,version=9p2000.L,msize="$MSIZE",cache=none hilrun "/newroot$RUN_DIR" ||
    fail "mount of the 9p run folder on $RUN_DIR"
[ -f "/newroot$RUN_DIR/guest.sh" ] || fail "no $RUN_DIR/guest.sh in the run folder"
for fs in proc sys dev; do
    mount --move "/$fs" "/newroot/$fs" || fail "mount --move /$fs"
done
exec switch_root /newroot /bin/sh "$RUN_DIR/guest.sh" "$RUN_DIR"
fail "switch_root"
