"""The node processes on a host without the kernel's CAN: python-can's
udp_multicast inside a private network namespace (issue 23, item 3), and its
refusal everywhere else.

The end-to-end run is ``hil run --netns -i udp_multicast``: recorder, plant
and controller as three processes, each from its config file, in a network
namespace of their own (root here; skipped where the kernel refuses one).
Counts are exact: loopback multicast loses nothing, the recorder hears every
frame of both nodes, each node every frame of the other and none of its own.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hil.common.netns import IFF_LOOPBACK, IFF_UP, private_network_check
from tests.linkids import STATE_PERIOD_S

pytestmark = pytest.mark.timeout(300)

REPO = Path(__file__).resolve().parents[2]


def _python(code: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO)


def _netns_available() -> bool:
    if not sys.platform.startswith("linux"):
        return False
    probe = _python("from hil.common.netns import enter_private_network as e; print(e())")
    return probe.returncode == 0


NETNS = _netns_available()
needs_netns = pytest.mark.skipif(not NETNS, reason="no private network namespace here "
                                 "(unshare(CLONE_NEWNET) refused)")
host_reaches_out = pytest.mark.skipif(private_network_check() is None,
                                      reason="this process's network has only loopbacks")


def test_only_a_network_of_loopbacks_is_private() -> None:
    lo = ("lo", IFF_LOOPBACK | IFF_UP)
    assert private_network_check([lo]) is None
    assert "eth0" in private_network_check([lo, ("eth0", IFF_UP)])
    assert "veth1" in private_network_check([lo, ("veth1", 0)])  # down still reaches out
    assert "no interface" in private_network_check([])


@host_reaches_out
def test_udp_multicast_is_refused_on_the_hosts_network(tmp_path: Path, capsys) -> None:
    from hil.cli import main
    from hil.common.bus import BusConfigError, create_bus
    from hil.common.loopbus import NamespacedMulticastBus, OutsidePrivateNetwork

    with pytest.raises(BusConfigError, match="runs inside a private network namespace only"):
        create_bus({"interface": "udp_multicast"})
    with pytest.raises(OutsidePrivateNetwork, match="its frames would reach the network"):
        NamespacedMulticastBus()
    for argv in (["run", "-i", "udp_multicast", "--out", str(tmp_path / "r")],
                 ["plant", "-i", "udp_multicast", "--duration", "0.1"],
                 ["record", "-i", "udp_multicast", "--out", str(tmp_path / "b.log")]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "refused here" in err[0], err
    assert not (tmp_path / "r" / "bus.log").exists() and not (tmp_path / "b.log").exists()


@needs_netns
def test_a_bus_hears_the_others_and_not_itself() -> None:
    result = _python("""
        import can
        from hil.common.bus import create_bus, is_test_bus
        from hil.common.netns import enter_private_network
        enter_private_network()
        a, b = (create_bus({"interface": "udp_multicast"}) for _ in range(2))
        # another group on the same port (a chain's car bus): it hears its own only
        other = create_bus({"interface": "udp_multicast", "channel": "239.74.163.3"})
        for k in range(5):
            a.send(can.Message(arbitration_id=0x100 + k, data=bytes([k]), is_extended_id=False))
        got = [b.recv(1.0) for _ in range(5)]
        print([m.arbitration_id for m in got], a.recv(0.2), a.own_dropped,
              is_test_bus("udp_multicast", "239.74.163.2"), got[0].channel,
              got[0].timestamp > 1e9, other.recv(0.2))
        for bus in (a, b, other):
            bus.shutdown()
    """)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split("\n")[0] == \
        "[256, 257, 258, 259, 260] None 5 True 239.74.163.2 True None"


@needs_netns
def test_the_node_processes_run_over_the_namespaced_bus(tmp_path: Path) -> None:
    out = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "-m", "hil", "run", "--netns", "--interface", "udp_multicast",
         "--duration", "2", "--state-timeout", "1", "--out", str(out), "--no-plots"],
        capture_output=True, text=True, timeout=240, cwd=REPO)
    assert result.returncode == 0, result.stdout + result.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["mode"] == "processes" and run["bus"]["interface"] == "udp_multicast"
    assert run["exit_codes"] == {"controller": 0, "plant": 0, "recorder": 0}
    # each node ran from the config file the engine wrote; the link's SecOC key (a
    # throw-away one on a test bus) went by the environment, never into a file
    for name, role in (("plant", "plant"), ("controller", "controller"),
                       ("recorder", "recorder")):
        text = (out / f"node.{name}.json").read_text()
        config = json.loads(text)
        assert config["node"] == role and config["bus"]["interface"] == "udp_multicast"
        assert config["secoc"] is True and not re.search(r"[0-9a-fA-F]{32}", text)
    controller = json.loads((out / "controller_summary.json").read_text())
    plant = json.loads((out / "plant_summary.json").read_text())
    recorder = json.loads((out / "recorder_summary.json").read_text())
    assert controller["fault"] is None and controller["samples"] == round(2 / STATE_PERIOD_S)  # 2 s
    # nothing lost, nothing heard twice: the recorder has every frame of both nodes,
    # the plant every frame of the controller (and none of its own)
    sent = {**controller["frames_sent"]}
    for frame_id, count in plant["frames_sent"].items():
        sent[frame_id] = sent.get(frame_id, 0) + count
    assert recorder["frames_by_id"] == sent
    assert plant["frames_received"] == controller["frames_sent"]
    assert plant["rejected_total"] == 0 and controller["ignored_frames"] == 0
    secoc = controller["secoc"], plant["secoc"]
    assert all(end["authenticated"] and end["verified"] > 0 for end in secoc)
    assert secoc[0]["key_check_value"] == secoc[1]["key_check_value"]
    assert not any(sum(end["refused"].values()) for end in secoc)
    assert (out / "busload.md").exists()


@needs_netns
def test_the_gateway_process_shows_the_car_side_live(tmp_path: Path) -> None:
    """``hil run --car --zenoh`` as processes: the gateway process publishes the
    car side itself (``hil gateway --zenoh``): car/commands row for row as its
    car_commands.csv, t_s from its first state sample; the car buses' messages
    as the BusSampler's replay of the run's car logs under the same rate bound;
    gateway/stats with the counts. The router, the subscriber and the run share
    one private network namespace (this test's helper enters it)."""
    pytest.importorskip("opendbc", reason="opendbc (the 'car' extra) is not installed")
    out, collected = tmp_path / "run", tmp_path / "collected.json"
    result = _python(f"""
        import json, subprocess, sys
        from hil.common.netns import enter_private_network
        enter_private_network()
        from tests.integration.zenoh_testutil import (
            Collector, free_port, open_client, start_router, wait_until)
        endpoint = f"tcp/127.0.0.1:{{free_port()}}"
        router = start_router(endpoint, timeout_s=60.0)
        session = open_client(endpoint)
        collector = Collector()
        sub = session.declare_subscriber("hil/carlive/**", collector)
        run = subprocess.run([sys.executable, "-m", "hil", "run", "-i", "udp_multicast",
            "--car", "TESLA_MODEL_3", "--car-interface", "udp_multicast",
            "--car-channel", "239.74.163.3", "--adas-channel", "239.74.163.4",
            "--scenario", "round-smooth", "--controller", "et-acc-car", "--duration", "3",
            "--no-plots", "--zenoh", "--connect", endpoint, "--vehicle", "carlive",
            "--out", {str(out)!r}], capture_output=True, text=True, timeout=180)
        final = lambda: any(s.get("final") for s in
                            collector.of("hil/carlive/gateway/stats"))
        arrived = run.returncode == 0 and wait_until(final, 30.0)
        sub.undeclare(); session.close(); router.kill()
        with open({str(collected)!r}, "w") as handle:
            json.dump({{"returncode": run.returncode, "output": run.stdout + run.stderr,
                       "arrived": arrived, "samples": [(k, p) for k, p, _, _ in
                                                       collector.samples]}}, handle)
    """, timeout=280)
    assert result.returncode == 0, result.stderr
    got = json.loads(collected.read_text())
    assert got["returncode"] == 0 and got["arrived"], got["output"][-3000:]
    by_topic: dict[str, list] = {}
    for key, payload in got["samples"]:
        by_topic.setdefault(key.removeprefix("hil/carlive/"), []).append(payload)
    gateway = json.loads((out / "gateway_summary.json").read_text())
    stats = gateway["telemetry"]
    from hil.telemetry.schema import validate

    for payload in by_topic["gateway/stats"]:  # the periodic ones and the final one
        validate("gateway/stats", payload)
    final = [s for s in by_topic["gateway/stats"] if s["final"]]
    assert len(final) == 1 and final[0]["car/commands"] == stats["car/commands"]
    assert stats["queue_drops"] == stats["no_session_drops"] == stats["publish_errors"] == 0
    _check_live_car_commands(out, by_topic.get("car/commands", []), stats)
    _check_live_car_buses(out, by_topic, stats)


def _check_live_car_commands(out: Path, published: list, stats: dict) -> None:
    """Row for row car_commands.csv, every cycle's, t_s from the first state sample."""
    import csv

    from hil.common.runfolder import CAR_COMMAND_COLUMNS
    from hil.viewers.schemas import CAR_COMMAND_FLAGS

    with open(out / "car_commands.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert stats["car/commands"] == len(rows) == len(published) > 200
    assert stats["car/commands_lost"] == 0
    origin = stats["origin_now_s"]  # a cycle's instant: the first with a state sample
    assert origin in {float(r["now_s"]) for r in rows}
    for row, payload in zip(rows, published):
        assert payload["t_s"] == float(row["now_s"]) - origin
        for name in CAR_COMMAND_COLUMNS:
            expected = float(row[name])
            assert payload[name] == (bool(expected) if name in CAR_COMMAND_FLAGS
                                     else expected), name


def _check_live_car_buses(out: Path, by_topic: dict, stats: dict) -> None:
    """car_bus/<Message>, adas_bus/<Message>: the BusSampler's replay of the run's
    car logs (the live rate bound, 20 Hz a message) over the stretch the gateway
    read, message for message (udp_multicast carries the sender's timestamps:
    the recorder's and the gateway's are the same)."""
    import can

    from hil.vehicle.cars import get_profile
    from hil.viewers.dbcdecode import DEFAULT_LIVE_RATE_HZ, BusSampler, resolve_dbc

    table = resolve_dbc(get_profile("TESLA_MODEL_3").dbc)
    expected: dict[str, list] = {}
    for group in ("car_bus", "adas_bus"):
        sampler = BusSampler(table, group, DEFAULT_LIVE_RATE_HZ)
        first, last = stats[group]["first_bus_time_s"], stats[group]["last_bus_time_s"]
        for msg in can.LogReader(str(out / f"{group}.log")):
            # the gateway's end opens later and closes first; the log keeps microseconds
            if not first - 5e-7 <= msg.timestamp <= last + 5e-7:
                continue
            found = sampler.sample(msg)
            if found is not None:
                expected.setdefault(found[0], []).append(found[1])
        assert stats[group]["published"] == sum(
            len(v) for k, v in expected.items() if k.startswith(group + "/"))
    live = {k: v for k, v in by_topic.items() if k.startswith(("car_bus/", "adas_bus/"))}
    assert {k: len(v) for k, v in live.items()} == {k: len(v) for k, v in expected.items()}
    envelope = ("wall_time_s", "seq", "bus_time_s")  # the publisher's, and the time
    for topic, rows in expected.items():
        assert [p["seq"] for p in live[topic]] == list(range(len(rows))), topic
        for payload, row in zip(live[topic], rows):  # bus_time_s to the log's microsecond
            assert abs(payload["bus_time_s"] - row["bus_time_s"]) <= 5e-7, topic
            assert {k: v for k, v in payload.items() if k not in envelope} == \
                {k: v for k, v in row.items() if k != "bus_time_s"}, topic
