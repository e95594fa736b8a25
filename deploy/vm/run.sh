#!/usr/bin/env bash
# Runs one command inside the test VM (stock Debian kernel under qemu, the
# host's own `/` as root file system over virtio-9p) with vcan0 up, and passes
# its stdout, stderr and exit status through.
#
#   deploy/vm/run.sh [--vcan1] [--vcan NAME]... [--timeout SECONDS] [--] COMMAND [ARG]...
#
# The command runs as root in the guest, in the current directory, with a
# subset of the environment (PATH, HOME, LANG, CI, PYTHON*, HIL_*, PYTEST_*,
# ...) plus HIL_IN_VM=1 and TMPDIR=/run/tmp (a guest tmpfs). The guest sees
# the host's files read-write (the same Python, virtualenv and checkout); it
# has no network device, only lo.
#
# Exit status: the command's; 124 when the hard time limit (--timeout,
# default HIL_VM_TIMEOUT=1800 s) killed the guest; 125 when the VM could not
# be prepared or booted or reported no status (the console log is shown).
# Assets are prepared on first use into $HIL_VM_CACHE (see prepare.sh).
# HIL_VM_KEEP=1 keeps the run folder (console.log, stdout, stderr, status);
# HIL_VM_QUIET=1 drops the one-line timing summary on stderr.
set -euo pipefail
# shellcheck source=common.sh
. "$(dirname "$0")/common.sh"

usage() { sed -n '2,20s/^# \{0,1\}//p' "$0"; }

VCANS=(vcan0)
TIMEOUT=$HIL_VM_TIMEOUT
while [ $# -gt 0 ]; do
    case "$1" in
        --vcan1) VCANS+=(vcan1); shift ;;
        --vcan) [ $# -ge 2 ] || hilvm_die "--vcan needs a name"; VCANS+=("$2"); shift 2 ;;
        --timeout) [ $# -ge 2 ] || hilvm_die "--timeout needs seconds"; TIMEOUT=$2; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        --) shift; break ;;
        -*) hilvm_die "unknown option $1 (see --help)" ;;
        *) break ;;
    esac
done
[ $# -gt 0 ] || { usage >&2; hilvm_die "no command given"; }
[[ "$TIMEOUT" =~ ^[0-9]+$ ]] && [ "$TIMEOUT" -gt 0 ] || hilvm_die "--timeout must be a positive integer (seconds), got '$TIMEOUT'"

command -v "$HIL_VM_QEMU" >/dev/null 2>&1 ||
    hilvm_die "'$HIL_VM_QEMU' not found: install Debian package qemu-system-x86 (all of the VM's needs: sudo deploy/vm/install-deps.sh)"

# Prepare (idempotent, fast once cached); its messages go to stderr.
"$HIL_VM_SCRIPT_DIR/prepare.sh" >/dev/null || exit 125
# shellcheck disable=SC1091
. "$HIL_VM_CACHE/assets.env"

RUN_ROOT=${HIL_VM_RUN_ROOT:-${TMPDIR:-/tmp}}
RUN_DIR=$(mktemp -d "$RUN_ROOT/hil-vm.XXXXXX")
RUN_DIR=$(cd "$RUN_DIR" && pwd -P)
[[ "$RUN_DIR" =~ ^[A-Za-z0-9_./-]+$ ]] ||
    hilvm_die "run folder '$RUN_DIR' has characters the kernel command line can't carry; set HIL_VM_RUN_ROOT"

QEMU_PID=
TAIL_PIDS=()
cleanup() {
    [ -n "$QEMU_PID" ] && kill "$QEMU_PID" 2>/dev/null || true
    for pid in "${TAIL_PIDS[@]}"; do kill "$pid" 2>/dev/null || true; done
    if [ -n "${HIL_VM_KEEP:-}" ]; then
        echo "hil-vm: run folder kept: $RUN_DIR" >&2
    else
        rm -rf "$RUN_DIR"
    fi
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# ---- what the guest reads ---------------------------------------------------
cp "$HIL_VM_SCRIPT_DIR/guest.sh" "$RUN_DIR/guest.sh"
cp "$HIL_VM_SCRIPT_DIR/../vcan-up.sh" "$RUN_DIR/vcan-up.sh"
echo "${VCANS[*]}" > "$RUN_DIR/vcans"
echo "$HIL_VM_MODULES_DIR" > "$RUN_DIR/modules_dir"
{
    echo '# written by deploy/vm/run.sh'
    for name in $(compgen -e | LC_ALL=C sort); do
        case "$name" in
            PATH|HOME|USER|LOGNAME|LANG|LANGUAGE|LC_*|TZ|TERM|CI|VIRTUAL_ENV|\
            PYTHON*|HIL_*|PYTEST_*|COLUMNS|NO_COLOR|FORCE_COLOR|RUST_LOG)
                printf 'export %s=%q\n' "$name" "${!name}" ;;
        esac
    done
    echo 'export HIL_IN_VM=1'
    # temporary files in a guest tmpfs: 9p cannot ftruncate an unlinked open
    # file (pytest's capture files are such), and they need not reach the host
    echo 'export TMPDIR=/run/tmp'
    printf 'cd %q || exit 125\n' "$PWD"
    printf 'exec'
    printf ' %q' "$@"
    printf '\n'
} > "$RUN_DIR/cmd.sh"
: > "$RUN_DIR/stdout"
: > "$RUN_DIR/stderr"
: > "$RUN_DIR/console.log"

# ---- boot -------------------------------------------------------------------
START_NS=$(date +%s%N)
timeout --kill-after=10 "$TIMEOUT" "$HIL_VM_QEMU" \
    -nodefaults -no-user-config -machine pc \
    -accel "$HIL_VM_ACCEL" -cpu "$HIL_VM_CPU" -smp "$HIL_VM_SMP" -m "$HIL_VM_MEM_MB" \
    -display none -monitor none -no-reboot \
    -serial "file:$RUN_DIR/console.log" \
    -kernel "$HIL_VM_VMLINUZ" -initrd "$HIL_VM_INITRD" \
    -append "console=ttyS0 loglevel=3 panic=-1 hilvm.run=$RUN_DIR ${HIL_VM_APPEND:-}" \
    -virtfs local,path=/,mount_tag=hostroot,security_model=passthrough,multidevs=remap \
    -virtfs "local,path=$RUN_DIR,mount_tag=hilrun,security_model=passthrough" \
    < /dev/null > "$RUN_DIR/qemu.out" 2>&1 &
QEMU_PID=$!
# stream the command's output live (tail exits once qemu is gone)
tail -n +1 -s 0.2 -f --pid="$QEMU_PID" "$RUN_DIR/stdout" & TAIL_PIDS+=($!)
tail -n +1 -s 0.2 -f --pid="$QEMU_PID" "$RUN_DIR/stderr" >&2 & TAIL_PIDS+=($!)
set +e
wait "$QEMU_PID"
QEMU_STATUS=$?
set -e
QEMU_PID=
for pid in "${TAIL_PIDS[@]}"; do wait "$pid" 2>/dev/null || true; done
TAIL_PIDS=()
WALL_S=$(( ($(date +%s%N) - START_NS) / 1000000 ))
WALL_S=$(printf '%d.%03d' $((WALL_S / 1000)) $((WALL_S % 1000)))

show_console() {
    echo "hil-vm: ---- last lines of the guest console ----" >&2
    tail -n 40 "$RUN_DIR/console.log" >&2 || true
    if [ -s "$RUN_DIR/qemu.out" ]; then
        echo "hil-vm: ---- qemu ----" >&2
        tail -n 20 "$RUN_DIR/qemu.out" >&2 || true
    fi
}

if [ -f "$RUN_DIR/status" ]; then
    STATUS=$(cat "$RUN_DIR/status")
    [ -n "${HIL_VM_QUIET:-}" ] || echo "hil-vm: guest up after $(cat "$RUN_DIR/boot_s" 2>/dev/null || echo '?') s (kernel uptime), command ran $(cat "$RUN_DIR/cmd_s" 2>/dev/null || echo '?') s, wall ${WALL_S} s, exit status $STATUS" >&2
    [ "$STATUS" = 125 ] && grep -q 'hil-vm guest:' "$RUN_DIR/console.log" && show_console
    exit "$STATUS"
fi
if [ "$QEMU_STATUS" = 124 ] || [ "$QEMU_STATUS" = 137 ]; then
    echo "hil-vm: error: guest killed after the time limit of ${TIMEOUT} s (wall ${WALL_S} s)" >&2
    show_console
    exit 124
fi
echo "hil-vm: error: the VM reported no exit status (qemu exit $QEMU_STATUS after ${WALL_S} s): it failed to boot or to start the command" >&2
show_console
exit 125
