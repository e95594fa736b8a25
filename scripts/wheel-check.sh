#!/usr/bin/env bash
# Proves the wheel: builds it from this checkout, installs it into a fresh
# virtualenv outside the checkout and runs `hil sim`, `hil run` and a short
# `hil run --car` from an empty folder there, so that nothing of the checkout
# (its DBC, presets, layouts or packages) can stand in for what the wheel
# ships. Prints each step; exits non-zero on the first failure.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
WORK=$(mktemp -d "${TMPDIR:-/tmp}/hil-wheel.XXXXXX")
trap 'rm -rf "$WORK"' EXIT
step() { echo "wheel-check: $*" >&2; }

step "building the wheel into $WORK/dist"
"$PYTHON" -m pip wheel --quiet --no-deps --wheel-dir "$WORK/dist" . 2>&1 \
    | grep -v "^WARNING: Location" >&2 || true
wheel=$(ls "$WORK"/dist/hil_can_stack-*.whl)
tops=$("$PYTHON" - "$wheel" <<'PY'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
print(" ".join(sorted({n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")})))
PY
)
step "top-level names in the wheel: $tops"
[ "$tops" = "controller_app hil plant_emulator" ] || { step "FAILED: the wheel must hold hil, controller_app and plant_emulator only"; exit 1; }

step "a fresh virtualenv in $WORK/venv, the wheel with its car extra"
"$PYTHON" -m venv "$WORK/venv"
"$WORK/venv/bin/python" -m pip install --quiet --upgrade pip 2>&1 | grep -v "^WARNING: Location" >&2 || true
"$WORK/venv/bin/python" -m pip install --quiet "$wheel[car]" 2>&1 | grep -v "^WARNING: Location" >&2 || true
"$WORK/venv/bin/python" -c "import hil" || { step "FAILED: the wheel did not install"; exit 1; }

mkdir "$WORK/cwd" && cd "$WORK/cwd"
export PYTHONPATH=  # nothing of the checkout on the path
origin=$("$WORK/venv/bin/python" -c "import hil, pathlib; print(pathlib.Path(hil.__file__).parent)")
case "$origin" in "$WORK"/venv/*) ;; *) step "FAILED: hil imported from $origin, not the fresh venv"; exit 1 ;; esac
step "$("$WORK/venv/bin/hil" --version) from $origin"
step "hil sim --scenario round --controller et-acc"
"$WORK/venv/bin/hil" sim --scenario round --controller et-acc --out sim --no-plots
step "hil run --scenario round --duration 10"
"$WORK/venv/bin/hil" run --scenario round --duration 10 --out run --no-plots
[ -s run/bus.log ] && [ -s run/metrics.json ] && [ -s run/busload.md ] || { step "FAILED: the run folder is incomplete"; ls run >&2; exit 1; }
step "hil run --car TESLA_MODEL_3 --scenario round-smooth --duration 5"
"$WORK/venv/bin/hil" run --car TESLA_MODEL_3 --scenario round-smooth --duration 5 --out car --no-plots
[ -s car/car_bus.log ] && [ -s car/truth.csv ] || { step "FAILED: the car run folder is incomplete"; ls car >&2; exit 1; }
step "ok: the wheel installs and runs outside the checkout"
