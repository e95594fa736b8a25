#!/usr/bin/env bash
# Creates .venv and installs the project with its test extras (idempotent).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
# the 'car' extra (opendbc, for hil/vehicle/) exists for Python >= 3.11, < 3.13 only;
# its environment marker makes pip skip it elsewhere, so say so
if ! .venv/bin/python -c 'import sys; sys.exit(0 if (3, 11) <= sys.version_info[:2] < (3, 13) else 1)'; then
    echo "setup.sh: $(.venv/bin/python -V) cannot run opendbc (needs >= 3.11, < 3.13):" \
         "hil/vehicle/ and its tests are skipped" >&2
fi
.venv/bin/python -m pip install --quiet -e '.[test,mf4,viewers,car]'
