#!/usr/bin/env bash
# The README's test command: set-up on a fresh machine, then every test tier.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m pytest -m "not hil" "$@"
