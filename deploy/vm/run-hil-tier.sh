#!/usr/bin/env bash
# Runs the `hil` pytest tier on real SocketCAN:
#   - directly, when this host has vcan0 (or we are inside the test VM);
#   - otherwise: first the host-side tests of the VM runner (they boot the VM
#     themselves and check that output and exit status pass through), then the
#     whole tier inside the test VM (deploy/vm/run.sh) with vcan0, vcan1 and
#     vcan2 up (the chain: the link, the car bus, the stock-ADAS bus).
# Extra arguments go to the pytest inside the VM (e.g. -k codec, -x). The
# tier's measurements (frame counts, canbusload verdict, deadline-miss rates)
# are printed by the tests and shown for passing tests too (-rP).
# Exit status: non-zero when any part failed (a failing test in the guest
# fails this script with pytest's own status).
# HIL_TIER_TIMEOUT (s, default 3300): hard limit of the guest run (it took 2,520 s
# on a loaded host on 2026-12-16; CI allows 90 min for everything).
# HIL_ARTIFACTS: where the tier keeps candump logs, canbusload output and
# summaries (default build/hil-artifacts in the checkout).
set -euo pipefail
# shellcheck source=common.sh
. "$(dirname "$0")/common.sh"
cd "$HIL_REPO_ROOT"
PYTHON=${HIL_PYTHON:-$HIL_REPO_ROOT/.venv/bin/python}
[ -x "$PYTHON" ] || hilvm_die "no $PYTHON: run scripts/setup.sh first (or set HIL_PYTHON)"
export HIL_ARTIFACTS=${HIL_ARTIFACTS:-$HIL_REPO_ROOT/build/hil-artifacts}
mkdir -p "$HIL_ARTIFACTS"

if [ -d /sys/class/net/vcan0 ] || [ "${HIL_IN_VM:-}" = 1 ]; then
    echo "hil tier: vcan0 present, running directly" >&2
    exec "$PYTHON" -m pytest -m hil tests/hil -rP "$@"
fi

# Byte-compile the project once on the host: Python in the guest is ~14x
# slower, and PYTHONDONTWRITEBYTECODE (if set) would make every process in the
# guest recompile every module.
packages=$(ls -d */__init__.py 2>/dev/null | xargs -n1 dirname | grep -vx tests | tr '\n' ' ')
# shellcheck disable=SC2086  # one word per package
"$PYTHON" -m compileall -q -j 0 $packages tests >/dev/null 2>&1 || true

status=0
echo "hil tier [host]: VM runner tests (output and exit status pass-through, time limit)" >&2
START=$(date +%s)
"$PYTHON" -m pytest -m "hil and vm_host" tests/hil -p no:cacheprovider || status=$?
echo "hil tier [host]: done in $(( $(date +%s) - START )) s, status $status" >&2

echo "hil tier [VM]: booting the test VM, running pytest -m hil tests/hil there" >&2
START=$(date +%s)
guest_status=0
# HIL_NO_JIT=1: the model's pure-Python RK4 (the same source as the compiled one,
# checked against it by the unit tests). Under the guest's emulated CPU numba's
# import and its cache load cost ~27 s per process that imports the model (a
# plant starts in 15 s instead of 42 s), more than the JIT saves at the tier's
# time scales.
"$HIL_VM_SCRIPT_DIR/run.sh" --vcan1 --vcan vcan2 --timeout "${HIL_TIER_TIMEOUT:-3300}" -- \
    env HIL_NO_JIT=1 "$PYTHON" -m pytest -m "hil and not vm_host" tests/hil -p no:cacheprovider -rP "$@" ||
    guest_status=$?
echo "hil tier [VM]: done in $(( $(date +%s) - START )) s, status $guest_status" \
     "(artifacts in $HIL_ARTIFACTS)" >&2
[ "$status" = 0 ] && status=$guest_status
exit "$status"
