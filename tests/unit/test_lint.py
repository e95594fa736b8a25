"""ruff and mypy as configured in pyproject.toml, in the fast tier.

A test rather than a step of scripts/test.sh: it runs wherever the fast tier
runs (bare ``pytest``, ``-m "not hil"``, CI), and a finding fails with the
tool's own report beside the other failures. Without the tool (an install
without the ``test`` extra) the test is skipped and says so; in CI (``CI``
set, as ``.ci/run`` does) a missing tool fails instead, so CI never passes
without linting.
"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RUFF_PATHS = ("hil", "controller_app", "plant_emulator", "tests", "scripts", "benchmarks")


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def _module_or_skip(module: str) -> None:
    if importlib.util.find_spec(module) is None:
        message = (f"{module} is not installed (it comes with the test extra: "
                   "pip install -e '.[test]')")
        if _in_ci():
            pytest.fail(message)
        pytest.skip(message)


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True,
                          text=True, timeout=600, check=False)


def test_ruff_check_passes() -> None:
    _module_or_skip("ruff")
    result = _run("ruff", "check", "--no-fix", "--output-format", "concise", *RUFF_PATHS)
    assert result.returncode == 0, result.stdout + result.stderr


def test_mypy_passes() -> None:
    _module_or_skip("mypy")
    result = _run("mypy")  # the files and settings of [tool.mypy]
    assert result.returncode == 0, result.stdout + result.stderr
