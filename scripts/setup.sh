#!/usr/bin/env bash
# Creates .venv and installs the project with its test extras (idempotent).
# Says what it does at each step: the install takes a minute or two on a
# fresh machine (numba, pyarrow, dask, opendbc, matplotlib).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
say() { echo "setup: $*" >&2; }
if [ -x .venv/bin/python ]; then
    say "using .venv ($(.venv/bin/python -V))"
else
    say "creating .venv with $("$PYTHON" -V)"
    "$PYTHON" -m venv .venv
fi
say "upgrading pip"
.venv/bin/python -m pip install --quiet --upgrade pip
# the 'car' extra (opendbc, for hil/vehicle/) exists for Python >= 3.11, < 3.13 only;
# its environment marker makes pip skip it elsewhere, so say so
if ! .venv/bin/python -c 'import sys; sys.exit(0 if (3, 11) <= sys.version_info[:2] < (3, 13) else 1)'; then
    say "$(.venv/bin/python -V) cannot run opendbc (needs >= 3.11, < 3.13):" \
        "hil/vehicle/ and its tests are skipped"
fi
say "installing the project (editable) with its extras test, mf4, viewers, car"
start=$(date +%s)
.venv/bin/python -m pip install --quiet -e '.[test,mf4,viewers,car]'
say "done in $(( $(date +%s) - start )) s: $(.venv/bin/hil --version)"
