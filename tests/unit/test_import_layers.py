"""Who may import whom (docs/architecture.md), checked on the source: every
import statement, also those inside functions (the lazy ones), except under
``if TYPE_CHECKING:``."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PROJECT = ("hil", "hil_common", "link", "runner", "controller_app", "plant_emulator",
           "simulation", "busload", "telemetry_bridge", "vehicle", "viewers", "sweep", "studies")
# math: step functions over explicit state; no bus, no network, no clock
PURE_MODULES = ("controller_app/law", "plant_emulator/model.py", "plant_emulator/safety.py",
                "link/supervision.py", "hil_common/validity.py", "controller_app/modes.py",
                "simulation/metrics.py")
IO_MODULES = ("can", "zenoh", "time", "socket", "threading", "subprocess", "asyncio")
# package -> the project packages it may import
ALLOWED = {
    "hil_common": set(),
    "link": {"hil_common"},
    "controller_app": {"hil_common", "link"},
    "plant_emulator": {"hil_common", "link"},
    "simulation": {"controller_app", "plant_emulator", "hil_common"},
    "busload": {"hil_common"},
    "telemetry_bridge": {"hil_common", "busload", "controller_app"},
    "vehicle": {"hil_common", "link", "controller_app", "plant_emulator", "simulation"},
    "viewers": {"hil_common", "busload", "telemetry_bridge", "controller_app"},
    "runner": {"hil_common", "link", "controller_app", "plant_emulator", "simulation",
               "busload", "telemetry_bridge", "vehicle", "viewers"},
    # studies run points through the offline loop or the run engines
    "sweep": {"hil_common", "busload", "controller_app", "plant_emulator", "simulation",
              "runner"},
    "studies": {"hil_common", "busload", "controller_app", "plant_emulator", "simulation",
                "runner"},
}


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    skipped: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.body:
                skipped.update(id(n) for n in ast.walk(child))
    found = []
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


def _files(package_or_file: str) -> list[Path]:
    path = ROOT / package_or_file
    return [path] if path.suffix == ".py" else sorted(path.rglob("*.py"))


@pytest.mark.parametrize("target", PURE_MODULES)
def test_the_math_imports_no_io(target: str) -> None:
    for path in _files(target):
        for line, module in _imports(path):
            assert module.split(".")[0] not in IO_MODULES, f"{path}:{line} imports {module}"


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_lower_layers_import_no_upper_package(package: str) -> None:
    for path in _files(package):
        for line, module in _imports(path):
            top = module.split(".")[0]
            if top in PROJECT and top != package:
                assert top in ALLOWED[package], f"{path}:{line} imports {module}"


def test_nothing_below_the_cli_imports_it_and_subcommands_stay_apart() -> None:
    for package in PROJECT:
        if package == "hil" or not (ROOT / package).is_dir():
            continue
        for path in _files(package):
            for line, module in _imports(path):
                assert module.split(".")[0] != "hil", f"{path}:{line} imports {module}"
    for path in (ROOT / "hil").glob("cmd_*.py"):
        for line, module in _imports(path):
            assert not module.startswith("hil.cmd_"), f"{path}:{line} imports {module}"
