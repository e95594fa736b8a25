"""Zenoh session configuration rules (no network: configs are only built)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.telemetry.config import (
    DEFAULT_ROUTER_ENDPOINT,
    ZenohConfigError,
    ZenohOptions,
    build_config,
    check_connect_endpoint,
    check_listen_endpoint,
    check_listen_endpoints,
    endpoint_host,
    parse_endpoint,
)
from hil.telemetry.keys import KeySpace, split_key

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"


def get(config, key):
    return json.loads(config.get_json(key))


@pytest.mark.parametrize("mode", ["client", "peer", "router"])
def test_defaults_are_loopback_and_multicast_off(mode) -> None:
    config = build_config(ZenohOptions(), default_mode=mode)
    assert get(config, "mode") == mode
    assert get(config, "scouting/multicast/enabled") is False
    assert get(config, "scouting/gossip/enabled") is False
    listen = get(config, "listen/endpoints")
    connect = get(config, "connect/endpoints")
    # zenoh's own default (tcp/[::]:0 for a peer) binds every interface: replaced
    assert listen == ([DEFAULT_ROUTER_ENDPOINT] if mode == "router" else [])
    assert connect == ([DEFAULT_ROUTER_ENDPOINT] if mode == "client" else [])


def test_config_file_cannot_enable_multicast(tmp_path, caplog) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", scouting: { multicast: { enabled: true } },'
                    ' listen: { endpoints: ["tcp/127.0.0.1:7999"] } }')
    config = build_config(ZenohOptions(config_file=str(path)))
    assert get(config, "scouting/multicast/enabled") is False
    assert get(config, "mode") == "peer"
    assert get(config, "listen/endpoints") == ["tcp/127.0.0.1:7999"]
    assert "multicast" in caplog.text


def test_command_line_overrides_file(tmp_path) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:1"] } }')
    config = build_config(ZenohOptions(config_file=str(path), mode="client",
                                       connect=("tcp/127.0.0.1:2", "tcp/[::1]:3")))
    assert get(config, "mode") == "client"
    assert get(config, "connect/endpoints") == ["tcp/127.0.0.1:2", "tcp/[::1]:3"]


@pytest.mark.parametrize("endpoint", ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "udp/0.0.0.0:1",
                                      "tls/[::]:7447"])
def test_wildcard_listen_is_refused(endpoint) -> None:
    with pytest.raises(ZenohConfigError, match="every network interface"):
        build_config(ZenohOptions(listen=(endpoint,)), "router")


# every spelling of "all interfaces" the resolver zenoh uses accepts (inet_aton
# numbers, IPv6 forms, v4-mapped, no host at all), on every IP protocol
WILDCARDS = ["tcp/0:7447", "tcp/[::0]:7447", "tcp/00.0.0.0:7447", "tcp/[::ffff:0.0.0.0]:7447",
             "tcp/[::ffff:0:0]:7447", "tcp/0.0:7447", "tcp/0.0.0:7447", "tcp/0x0:7447",
             "tcp/0x00000000:7447", "tcp/000:7447", "tcp/:::7447", "tcp/::0:7447",
             "tcp/[0:0:0:0:0:0:0:0]:7447", "tcp/[::%lo]:7447", "tcp/:7447", "TCP/0.0.0.0:1",
             "udp/0:7447", "quic/[::]:7447", "tls/00.0.0.0:7447", "ws/0:7447",
             "tcp/0.0.0.0:7447#iface=lo", "tcp/0.0.0.0:7447?prio=1-7",
             "vsock/VMADDR_CID_ANY:7447", "vsock/-1:7447", "vsock/4294967295:7447"]


@pytest.mark.parametrize("endpoint", WILDCARDS)
def test_every_spelling_of_a_wildcard_listen_is_refused(endpoint) -> None:
    with pytest.raises(ZenohConfigError, match="every network interface"):
        check_listen_endpoint(endpoint)
    with pytest.raises(ZenohConfigError, match="every network interface"):
        build_config(ZenohOptions(listen=(endpoint,)), "router")


@pytest.mark.parametrize("endpoint, message", [
    ("udp/224.0.0.224:7447", "multicast"),  # zenoh's scouting group
    ("tcp/[ff02::1]:7447", "multicast"),
    ("tcp/[::ffff:239.1.2.3]:7447", "multicast"),
    ("tcp/255.255.255.255:7447", "broadcast"),
    ("tcp/bench.example:7447", "names a host"),  # decided without DNS: names are refused
    ("tcp/0.0.0.0.nip.io:7447", "names a host"),
])
def test_multicast_broadcast_and_host_names_are_refused_as_listen(endpoint, message) -> None:
    with pytest.raises(ZenohConfigError, match=message):
        check_listen_endpoint(endpoint)


@pytest.mark.parametrize("endpoint", [
    "tcp/127.0.0.1:7447", "tcp/127.1:7447", "tcp/[::1]:7447", "tcp/::1:7447",
    "tcp/localhost:7447", "tcp/LOCALHOST.:7447", "tls/127.0.0.1:7447?prio=1-7#iface=lo",
    "tcp/10.0.0.5:0", "udp/127.0.0.1:7447", "tcp/[fe80::1%eth0]:7447",
    "unixsock-stream//tmp/hil.sock", "vsock/VMADDR_CID_LOCAL:7447"])
def test_one_interface_listen_endpoints_pass(endpoint) -> None:
    check_listen_endpoint(endpoint)


def test_parsed_addresses() -> None:
    assert str(parse_endpoint("tcp/0x7f.1:7447").ip) == "127.0.0.1"  # inet_aton form
    assert str(parse_endpoint("tcp/[::ffff:127.0.0.1]:1").ip.ipv4_mapped) == "127.0.0.1"
    assert parse_endpoint("tcp/localhost:7447").ip is None  # a name
    assert parse_endpoint("tls/[::1]:7448#x=y").port == 7448


@pytest.mark.parametrize("endpoint, message", [
    ("tcp/127.0.0.1:99999", "0..65535"), ("tcp/127.0.0.1:-1", "0..65535"),
    ("tcp/127.0.0.1:", "0..65535"), ("tcp/127.0.0.1:http", "0..65535"),
    ("tcp/127.0.0.1", "no :port"), ("tcp127.0.0.1", "no <protocol>/"), ("7447", "no <proto"),
    ("foo/127.0.0.1:7447", "unknown protocol"), ("tcp/256.1.1.1:7447", "not an IPv4"),
    ("tcp/1.2.3.4.5:7447", "not an IPv4"), ("tcp/[::1:7447", r"written \[address\]:port"),
    ("tcp/[::g]:7447", "not an IPv6"), ("tcp/1:2:7447", "not an IPv6"),
    ("tcp/127.0.0.1:0", "port 0"), ("udp/224.0.0.224:7447", "multicast"),
])
def test_bad_connect_endpoints_are_clear_errors(endpoint, message) -> None:
    with pytest.raises(ZenohConfigError, match=message):
        check_connect_endpoint(endpoint)


def test_connect_to_a_host_name_is_fine() -> None:
    assert check_connect_endpoint("tcp/router.lab.example:7447").host == "router.lab.example"


def test_wildcard_listen_in_a_file_is_refused(tmp_path) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "router", listen: { endpoints: ["tcp/0.0.0.0:7447"] } }')
    with pytest.raises(ZenohConfigError, match="every network interface"):
        build_config(ZenohOptions(config_file=str(path)))
    path.write_text('{ mode: "peer", listen: { endpoints: { peer: ["tcp/00.0.0.0:7448"] } } }')
    with pytest.raises(ZenohConfigError, match="every network interface"):
        build_config(ZenohOptions(config_file=str(path)))
    path.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:70000"] } }')
    with pytest.raises(ZenohConfigError, match=r"0..65535"):
        build_config(ZenohOptions(config_file=str(path)))


def test_extras_cannot_undo_the_rules() -> None:
    with pytest.raises(ZenohConfigError):
        build_config(ZenohOptions(extra={"scouting/multicast/enabled": True}))
    with pytest.raises(ZenohConfigError):
        build_config(ZenohOptions(extra={"listen/endpoints": ["tcp/[::]:0"]}), "peer")


@pytest.mark.parametrize("bad", ["", "tcp", "7447", "tcp/:7447"])
def test_malformed_endpoints_are_clear_errors(bad) -> None:
    with pytest.raises(ZenohConfigError):
        check_listen_endpoints([bad])


def test_endpoint_host() -> None:
    assert endpoint_host("tcp/127.0.0.1:7447") == "127.0.0.1"
    assert endpoint_host("tls/[::1]:7447") == "[::1]"
    assert endpoint_host("tcp/localhost:7447#iface=lo") == "localhost"


def test_missing_or_broken_file_and_bad_mode(tmp_path) -> None:
    with pytest.raises(ZenohConfigError, match="does not exist"):
        build_config(ZenohOptions(config_file=str(tmp_path / "missing.json5")))
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(ZenohConfigError, match="cannot read"):
        build_config(ZenohOptions(config_file=str(broken)))
    with pytest.raises(ZenohConfigError, match="mode"):
        build_config(ZenohOptions(mode="satellite"))
    with pytest.raises(ZenohConfigError, match="needs a listen"):
        build_config(ZenohOptions(listen=()), "router")


@pytest.mark.parametrize("path", sorted(DEPLOY.glob("*.json5")), ids=lambda p: p.name)
def test_every_shipped_config_follows_the_rules(path) -> None:
    text = path.read_text()
    assert text.lstrip().startswith("//"), "example configs are commented"
    config = build_config(ZenohOptions(config_file=str(path)))
    mode = get(config, "mode")
    assert get(config, "scouting/multicast/enabled") is False
    endpoints = get(config, "listen/endpoints") + get(config, "connect/endpoints")
    assert endpoints and all(endpoint_host(e) == "127.0.0.1" for e in endpoints)
    if mode == "router" and ("acl" in path.name or "usrpwd" in path.name):
        acl = get(config, "access_control")
        assert acl["enabled"] is True and acl["default_permission"] == "deny"


def test_no_private_key_is_committed() -> None:
    for path in DEPLOY.rglob("*"):
        if path.is_file():
            assert "PRIVATE KEY-----" not in path.read_text(errors="replace"), path


def test_key_space() -> None:
    keys = KeySpace("lab/hil", "bench-2")
    assert keys.key("command/traction") == "lab/hil/bench-2/command/traction"
    assert keys.all == "lab/hil/bench-2/**"
    assert keys.topic_of("lab/hil/bench-2/state") == "state"
    assert keys.topic_of("lab/hil/other/state") is None
    assert split_key("hil/b1/controller/trigger") == ("b1", "controller/trigger")
    assert split_key("hil/b1") is None and split_key("other/b1/state") is None
    for bad in ("a*", "", "a/b", "x y", "$x", "a?b"):
        with pytest.raises(ValueError):
            KeySpace("hil", bad)
    with pytest.raises(ValueError):
        KeySpace("hil//x", "b")
