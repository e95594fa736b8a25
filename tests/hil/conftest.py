"""The ``hil`` tier: tests on real SocketCAN (vcan), with real peers.

Where these tests run:

* on a Linux host that has ``vcan0`` (``sudo deploy/vcan-up.sh``):
  ``.venv/bin/pytest -m hil tests/hil``;
* anywhere else (this project's CI machine has no CAN in its kernel) inside
  the test VM: ``deploy/vm/run-hil-tier.sh`` (boots a stock Debian kernel
  under qemu with vcan0 up and runs the same pytest command there).

Tests that need SocketCAN are skipped, with that advice, when there is no
``vcan0`` and we are not inside the VM; inside the VM a missing vcan0 is an
error, not a skip. Tests marked ``vm_host`` run on the host and boot the VM
themselves (``deploy/vm/run.sh``); they are skipped inside the VM (no nested
VM) and, on a developer machine without qemu, skipped with the install hint;
in CI (``CI=true``) a missing qemu fails them loudly.
"""
from __future__ import annotations

import os
import shutil
import socket
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
VM_RUNNER = REPO_ROOT / "deploy" / "vm" / "run.sh"
HERE = Path(__file__).resolve().parent

IN_VM = os.environ.get("HIL_IN_VM") == "1"
IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")
CHANNEL = os.environ.get("HIL_VCAN_CHANNEL", "vcan0")

HOW_TO_RUN = ("run the tier in the test VM: deploy/vm/run-hil-tier.sh "
              "(needs qemu-system-x86, busybox-static, cpio, kmod, can-utils: "
              "sudo deploy/vm/install-deps.sh), or on a Linux host with vcan: "
              "sudo deploy/vcan-up.sh && .venv/bin/pytest -m hil tests/hil")


def vcan_present(channel: str = CHANNEL) -> bool:
    return Path("/sys/class/net", channel).is_dir()


def socketcan_available() -> bool:
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "vm_host: runs on the host and boots the test VM (deploy/vm/run.sh)")


def pytest_report_header(config: pytest.Config) -> list[str]:
    where = "inside the test VM" if IN_VM else "on the host"
    return [f"hil tier: {where}; {CHANNEL} {'present' if vcan_present() else 'absent'}; "
            f"SocketCAN {'available' if socketcan_available() else 'unavailable'}"]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    qemu = shutil.which(os.environ.get("HIL_VM_QEMU", "qemu-system-x86_64"))
    for item in items:
        if HERE not in Path(str(item.fspath)).resolve().parents:
            continue
        if item.get_closest_marker("vm_host"):
            if IN_VM:
                item.add_marker(pytest.mark.skip(
                    reason="boots the test VM: runs on the host, not nested"))
            elif not qemu and not IN_CI:
                item.add_marker(pytest.mark.skip(
                    reason="qemu-system-x86_64 not found; " + HOW_TO_RUN))
            # in CI without qemu: run, and fail loudly (the runner exits 125)
        elif not vcan_present() and not IN_VM:
            item.add_marker(pytest.mark.skip(reason=f"no {CHANNEL} on this host; " + HOW_TO_RUN))


@pytest.fixture(scope="session")
def vcan_channel() -> str:
    """The SocketCAN channel of the tier (vcan0, or HIL_VCAN_CHANNEL)."""
    if not vcan_present():
        pytest.fail(f"{CHANNEL} is missing although the test runs in the VM "
                    "(guest.sh should have brought it up)")
    if not socketcan_available():
        pytest.fail("socket(AF_CAN, SOCK_RAW, CAN_RAW) failed although "
                    f"{CHANNEL} exists")
    return CHANNEL


@pytest.fixture
def socketcan_bus_factory(vcan_channel):
    """Opens python-can socketcan buses on the tier's channel; all closed at teardown."""
    import can

    buses = []

    def make(**kwargs):
        bus = can.Bus(interface="socketcan", channel=vcan_channel, **kwargs)
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        bus.shutdown()


@pytest.fixture(scope="session", autouse=True)
def tier_secoc_key():
    """The tier's throw-away SecOC key (tests under tests/hil only): every node
    it starts (hil plant, hil controller, hil gateway, hil run's nodes)
    inherits it through the environment, so the link is authenticated as on a
    vehicle; never printed."""
    previous = os.environ.get("HIL_SECOC_KEY")
    os.environ["HIL_SECOC_KEY"] = previous or os.urandom(16).hex()
    yield
    if previous is None:
        os.environ.pop("HIL_SECOC_KEY", None)

