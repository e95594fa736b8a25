"""Who may import whom (docs/architecture.md), checked on the source: every
import statement, also those inside functions (the lazy ones), except under
``if TYPE_CHECKING:``."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# the layers: hil's subpackages and the two node packages beside it
PROJECT = ("hil.cli", "hil.common", "hil.link", "hil.runner", "controller_app", "plant_emulator",
           "hil.simulation", "hil.busload", "hil.telemetry", "hil.vehicle", "hil.viewers",
           "hil.sweep", "hil.studies")
# math: step functions over explicit state; no bus, no network, no clock
PURE_MODULES = ("controller_app/law", "plant_emulator/model.py", "plant_emulator/safety.py",
                "hil/link/supervision.py", "hil/common/validity.py", "controller_app/modes.py",
                "hil/simulation/metrics.py")
IO_MODULES = ("can", "zenoh", "time", "socket", "threading", "subprocess", "asyncio")
# package -> the project packages it may import
ALLOWED = {
    "hil.common": set(),
    "hil.link": {"hil.common"},
    "controller_app": {"hil.common", "hil.link"},
    "plant_emulator": {"hil.common", "hil.link"},
    "hil.simulation": {"controller_app", "plant_emulator", "hil.common"},
    "hil.busload": {"hil.common"},
    "hil.telemetry": {"hil.common", "hil.busload", "controller_app"},
    "hil.vehicle": {"hil.common", "hil.link", "controller_app", "plant_emulator", "hil.simulation"},
    # the viewers read a car run's DBC name from the car's profile (hil.vehicle.cars)
    "hil.viewers": {"hil.common", "hil.busload", "hil.telemetry", "controller_app",
                    "hil.vehicle"},
    "hil.runner": {"hil.common", "hil.link", "controller_app", "plant_emulator", "hil.simulation",
                   "hil.busload", "hil.telemetry", "hil.vehicle", "hil.viewers"},
    # studies run points through the offline loop or the run engines
    # (and the car layer below them: the sweep's car engine runs an emulated car)
    "hil.sweep": {"hil.common", "hil.busload", "controller_app", "plant_emulator",
                  "hil.simulation", "hil.runner", "hil.vehicle"},
    "hil.studies": {"hil.common", "hil.busload", "controller_app", "plant_emulator",
                    "hil.simulation", "hil.runner", "hil.vehicle"},
}


def _layer(module: str) -> str | None:
    """The layer a dotted module name belongs to (``hil.link.safety`` ->
    ``hil.link``); None outside the project. ``hil`` itself (its version) is
    below everything."""
    parts = module.split(".")
    if parts[0] == "hil":
        return ".".join(parts[:2]) if len(parts) > 1 and ".".join(parts[:2]) in PROJECT else None
    return parts[0] if parts[0] in PROJECT else None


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
    path = ROOT / package_or_file.replace(".", "/") if not package_or_file.endswith(".py") \
        else ROOT / package_or_file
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
            layer = _layer(module)
            if layer is not None and layer != package:
                assert layer in ALLOWED[package], f"{path}:{line} imports {module}"


def test_every_module_of_hil_is_in_a_layer() -> None:
    for path in (ROOT / "hil").rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("").as_posix().replace("/", ".")
        if rel in ("hil.__init__", "hil.__main__"):
            continue
        assert _layer(rel) is not None, f"{rel} belongs to no layer of docs/architecture.md"


def test_nothing_below_the_cli_imports_it_and_subcommands_stay_apart() -> None:
    for package in PROJECT:
        if package == "hil.cli":
            continue
        for path in _files(package):
            for line, module in _imports(path):
                assert _layer(module) != "hil.cli" and module != "hil.__main__", \
                    f"{path}:{line} imports {module}"
    for path in (ROOT / "hil" / "cli").glob("cmd_*.py"):
        for line, module in _imports(path):
            assert not module.startswith("hil.cli.cmd_"), f"{path}:{line} imports {module}"
