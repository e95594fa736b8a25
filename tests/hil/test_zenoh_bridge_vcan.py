"""The Zenoh bridge on real SocketCAN (vcan0): ``hil bridge -i socketcan``
as its own process, a router process, frames from python-can (and a
malformed one from can-utils ``cansend`` when installed), the subscriber in
the test process. Every state sample and command arrives; undecodable frames
are counted and published.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tierutil import STARTUP_ALLOWANCE_S

# router and bridge start in the VM in up to a minute each
pytestmark = [pytest.mark.hil, pytest.mark.timeout(int(2 * STARTUP_ALLOWANCE_S + 120))]

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "integration"))


def test_bridge_on_vcan(vcan_channel, socketcan_bus_factory) -> None:
    import can
    from zenoh_testutil import (
        HIL,
        Collector,
        Proc,
        free_port,
        open_client,
        start_router,
        wait_until,
    )

    from hil.common.codec import Codec, PlantMotion, PlantPose, TractionCommand

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start_router(endpoint, timeout_s=STARTUP_ALLOWANCE_S)
    bridge = Proc([*HIL, "bridge", "-i", "socketcan", "-c", vcan_channel, "--connect",
                   endpoint, "--vehicle", "vcan"], name="bridge")
    session = open_client(endpoint)
    try:
        collector = Collector()
        session.declare_subscriber("hil/vcan/**", collector)
        assert bridge.wait_line("listening on", STARTUP_ALLOWANCE_S), bridge.output()
        # routes settled: the bridge's periodic stats (1 s) reach this subscriber
        assert wait_until(lambda: collector.count("hil/vcan/bridge/stats") >= 1,
                          STARTUP_ALLOWANCE_S), bridge.output()
        codec = Codec()
        bus = socketcan_bus_factory()
        samples = 300
        for k in range(samples):
            bus.send(codec.encode(PlantPose(x_m=0.01 * k, y_m=0.0, counter=k % 16)))
            bus.send(codec.encode(PlantMotion(psi_rad=0.0, u_mps=1.0, v_mps=0.0, r_radps=0.0,
                                              counter=k % 16)))
            if k % 10 == 0:
                bus.send(codec.encode(TractionCommand(traction_n=50.0, counter=(k // 10) % 16)))
            time.sleep(0.002)
        bus.send(can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False))
        expected_undecodable = 1
        cansend = shutil.which("cansend")
        if cansend:  # a real peer: a TractionCommand with a wrong DLC
            subprocess.run([cansend, vcan_channel, "0C8#0102"], check=True, timeout=10)
            expected_undecodable += 1
        assert wait_until(lambda: collector.count("hil/vcan/state") == samples
                          and collector.count("hil/vcan/bridge/undecodable")
                          == expected_undecodable, 20.0), \
            (collector.count("hil/vcan/state"), bridge.output())
        assert collector.count("hil/vcan/command/traction") == samples // 10
        reasons = sorted(p["reason"] for p in collector.of("hil/vcan/bridge/undecodable"))
        assert reasons == sorted(["unknown_id"] + (["dlc"] if cansend else []))
        assert bridge.process.poll() is None
    finally:
        session.close()
        code = bridge.stop()
        router.stop()
    assert code == 0, bridge.output()
