#!/usr/bin/env bash
# The README's test command: set-up on a fresh machine, then every test tier.
#   fast tiers (unit, integration) on the host: pytest -m "not hil"
#   hil tier on real SocketCAN: directly if this host has vcan0, else in the
#   test VM (deploy/vm/run-hil-tier.sh). HIL_TIER=auto|vm|host|off (default
#   auto). In CI (CI=true) a VM that cannot start fails the run; elsewhere a
#   machine without qemu skips the tier with a message on how to run it.
#   the wheel: built, installed in a fresh venv outside the checkout, and run
#   from there (scripts/wheel-check.sh; WHEEL_CHECK=off skips it)
#   the README's commands, run in order (scripts/readme_check.py; README_CHECK=off
#   skips it)
# Extra arguments go to the fast-tier pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m pytest -m "not hil" "$@"
if [ "${WHEEL_CHECK:-on}" != off ]; then
    bash scripts/wheel-check.sh
fi
# the README's commands, in order, as on a clean clone (README_CHECK=off skips it)
if [ "${README_CHECK:-on}" != off ]; then
    .venv/bin/python scripts/readme_check.py
fi

HIL_TIER=${HIL_TIER:-auto}
is_ci() { case "${CI:-}" in 1|true|TRUE|True|yes) return 0 ;; *) return 1 ;; esac; }
case "$HIL_TIER" in
    off)
        echo "hil tier: skipped (HIL_TIER=off)" >&2
        exit 0 ;;
    host)
        exec .venv/bin/python -m pytest -m hil tests/hil ;;
    vm|auto)
        if [ "$HIL_TIER" = auto ] && [ -d /sys/class/net/vcan0 ]; then
            exec bash deploy/vm/run-hil-tier.sh
        fi
        if ! command -v "${HIL_VM_QEMU:-qemu-system-x86_64}" >/dev/null 2>&1; then
            if is_ci || [ "$HIL_TIER" = vm ]; then
                echo "hil tier: FAILED: no vcan0 and no qemu-system-x86_64 to boot the test VM" \
                     "(install: sudo deploy/vm/install-deps.sh)" >&2
                exit 1
            fi
            echo "hil tier: SKIPPED: this host has no vcan0 and no qemu. To run it:" >&2
            echo "  in the test VM:   sudo deploy/vm/install-deps.sh && deploy/vm/run-hil-tier.sh" >&2
            echo "  on a vcan host:   sudo deploy/vcan-up.sh && .venv/bin/pytest -m hil tests/hil" >&2
            exit 0
        fi
        exec bash deploy/vm/run-hil-tier.sh ;;
    *)
        echo "scripts/test.sh: HIL_TIER must be auto, vm, host or off (got '$HIL_TIER')" >&2
        exit 2 ;;
esac
