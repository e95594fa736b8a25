#!/bin/sh
# PID 1 of the test VM after switch_root into the host's own `/` (9p).
# Called as: guest.sh RUN_DIR. run.sh copied this file and wrote into RUN_DIR:
#   vcans        names of the vcan interfaces to bring up (vcan0 [vcan1 ...])
#   vcan-up.sh   copy of deploy/vcan-up.sh
#   modules_dir  the unpacked kernel's lib/modules (bound on /lib/modules)
#   cmd.sh       exports (PATH, HOME, CI, HIL_*, ...), cd to the host's cwd,
#                exec of the command, quoted for bash
# and reads back: stdout, stderr (streamed live by run.sh), status (exit code).
RUN_DIR=$1
export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin

poweroff_now() {
    sync
    echo o > /proc/sysrq-trigger
    sleep 30
}
log() { echo "hil-vm guest: $*"; }   # console (ttyS0) -> RUN_DIR/console.log

# Guest-private file systems over the host's (the host's stay untouched).
mount -t tmpfs -o mode=1777 tmpfs /dev/shm 2>/dev/null || { mkdir -p /dev/shm && mount -t tmpfs -o mode=1777 tmpfs /dev/shm; }
mkdir -p /dev/pts && mount -t devpts devpts /dev/pts
mount -t tmpfs tmpfs /run
mkdir -p /run/tmp && chmod 1777 /run/tmp   # TMPDIR of the command
# modprobe in the guest finds the unpacked kernel's modules (vcan-up.sh uses it)
if [ -d /lib/modules ] && [ -s "$RUN_DIR/modules_dir" ] && [ -d "$(cat "$RUN_DIR/modules_dir")" ]; then
    mount --bind "$(cat "$RUN_DIR/modules_dir")" /lib/modules
fi
hostname hil-vm 2>/dev/null || true

ip link set lo up || log "cannot bring up lo"
status=0
for dev in $(cat "$RUN_DIR/vcans"); do
    if ! HIL_VCAN_QUIET=1 sh "$RUN_DIR/vcan-up.sh" "$dev"; then
        log "cannot bring up $dev"
        status=125
    fi
done

if [ "$status" = 0 ]; then
    # cmd.sh sets the host's environment subset and cwd, then execs the command
    cut -d' ' -f1 /proc/uptime > "$RUN_DIR/boot_s"
    env -i /bin/bash "$RUN_DIR/cmd.sh" \
        >> "$RUN_DIR/stdout" 2>> "$RUN_DIR/stderr" < /dev/null
    status=$?
    awk -v b="$(cat "$RUN_DIR/boot_s")" '{printf "%.2f\n", $1 - b}' /proc/uptime > "$RUN_DIR/cmd_s"
fi
echo "$status" > "$RUN_DIR/status.tmp" && mv "$RUN_DIR/status.tmp" "$RUN_DIR/status"
poweroff_now
