"""The shipped access-control examples really refuse an unauthorised put.

Router (``hil router --config deploy/zenoh/router-*.json5``) and bench
(``hil bridge --config deploy/zenoh/client-*-bench1.json5 --replay``) run as
separate processes on loopback TLS; the test process holds a reader session
and an intruder session. Certificates and the user dictionary are generated
at test time (deploy/zenoh/make-certs.sh), never committed.
"""
from __future__ import annotations

import json
import secrets
import subprocess
from pathlib import Path

import pytest
from zenoh_testutil import (
    DEPLOY,
    HIL,
    Collector,
    Proc,
    free_port,
    open_client,
    start_router,
    wait_until,
    write_scenario_log,
)

pytestmark = pytest.mark.timeout(120)

MARKER = "unauthorised-write"


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    """A test CA with router, bench1 and monitor certificates, and a second,
    foreign CA (in other/) whose certificates the router must not accept."""
    import shutil

    if shutil.which("openssl") is None:
        pytest.fail("these tests generate their certificates with openssl: "
                    "apt-get install openssl")
    root = tmp_path_factory.mktemp("pki")
    subprocess.run(["sh", str(DEPLOY / "make-certs.sh"), "certs", "bench1", "monitor"],
                   cwd=root, check=True, capture_output=True, timeout=60)
    subprocess.run(["sh", str(DEPLOY / "make-certs.sh"), "other/certs", "bench1"],
                   cwd=root, check=True, capture_output=True, timeout=60)
    return root


@pytest.fixture(autouse=True)
def _in_pki(pki: Path, monkeypatch) -> None:
    """The shipped configs name certs/ and users.txt relative to the working
    directory (like zenohd): run from the folder that holds them."""
    monkeypatch.chdir(pki)


def _users(root: Path) -> dict[str, str]:
    users = {name: secrets.token_hex(12) for name in ("bench1", "monitor", "router")}
    (root / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in users.items()))
    return users


def _client_config(root: Path, template: str, password: str | None = None) -> Path:
    """The shipped client file, with only the password filled in."""
    text = (DEPLOY / template).read_text()
    if password is not None:
        assert "CHANGE-ME" in text
        text = text.replace("CHANGE-ME", password)
    path = root / template
    path.write_text(text)
    return path


def _start_bench(root: Path, endpoint: str, config: Path) -> Proc:
    log = root / "bench.log"
    if not log.exists():
        write_scenario_log(log, seconds=30.0)
    return Proc([*HIL, "bridge", "--config", str(config), "--connect", endpoint,
                 "--vehicle", "bench1", "--replay", str(log), "--replay-speed", "1"],
                cwd=root, name="bench")


def _probe(reader, intruder, collector: Collector) -> dict:
    """Intruder writes on the bench's keys and offers a fake status; report
    what the reader saw."""
    fake = intruder.declare_queryable(
        "hil/bench1/status", lambda q: q.reply("hil/bench1/status", json.dumps({"fake": MARKER})))
    writers = [intruder.declare_publisher(key)
               for key in ("hil/bench1/command/traction", "hil/bench1/state")]
    try:
        # the intruder's session knows a subscriber exists, so it really sends
        # its puts to the router (a zenoh client drops puts nobody subscribed to)
        matched = wait_until(lambda: all(w.matching_status.matching for w in writers), 10.0)
        for _ in range(10):
            writers[0].put(json.dumps({"traction_n": 9999.0, "marker": MARKER}))
            writers[1].put(json.dumps({"marker": MARKER}))
        import zenoh

        # A sentinel instead of an observation window: the router handles one
        # link's messages in order, so once the bench has answered a query the
        # intruder sent after its puts, each put was forwarded or refused; the
        # reader's query below, sent after that, is answered on the reader's
        # link after every forwarded put, so its subscriber has seen them all.
        answered = [r.ok.payload.to_bytes().decode() for r in
                    intruder.get("hil/bench1/status", timeout=3.0,
                                 consolidation=zenoh.ConsolidationMode.NONE)
                    if r.ok is not None]
        assert any(MARKER not in r for r in answered), \
            f"the intruder's query after its puts got no answer from the bench: {answered}"

        # no consolidation: every replier's answer, not only the latest per key
        replies = [r.ok.payload.to_bytes().decode() for r in
                   reader.get("hil/bench1/status", timeout=3.0,
                              consolidation=zenoh.ConsolidationMode.NONE)
                   if r.ok is not None]
    finally:
        fake.undeclare()
        for writer in writers:
            writer.undeclare()
    seen = [p for k, p, _, _ in collector.samples if isinstance(p, dict) and p.get("marker")]
    return {"intruder_matched": matched, "intruder_samples_seen": len(seen),
            "fake_replies": sum(MARKER in r for r in replies),
            "bench_replies": sum(MARKER not in r for r in replies),
            "bench_states": collector.count("hil/bench1/state")}


def _run_case(root: Path, router_config: str, reader_cfg: Path, intruder_cfg: Path,
              bench_cfg: Path) -> dict:
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = start_router(endpoint, DEPLOY / router_config, cwd=root)
    bench = None
    sessions = []
    try:
        bench = _start_bench(root, endpoint, bench_cfg)
        reader = open_client(endpoint, reader_cfg)
        sessions.append(reader)
        collector = Collector()
        sub = reader.declare_subscriber("hil/**", collector)
        assert wait_until(lambda: collector.count("hil/bench1/state") > 10, 20.0), \
            f"reader gets no bench telemetry\nbench:\n{bench.output()}\nrouter:\n{router.output()}"
        intruder = open_client(endpoint, intruder_cfg)
        sessions.append(intruder)
        result = _probe(reader, intruder, collector)
        sub.undeclare()
        assert bench.process.poll() is None, bench.output()
        return result
    finally:
        for session in sessions:
            session.close()
        if bench is not None:
            bench.stop()
        router.stop()


def test_mtls_acl_refuses_put_from_other_certificate(pki: Path) -> None:
    monitor = DEPLOY / "client-mtls-monitor.json5"
    result = _run_case(pki, "router-mtls-acl.json5", monitor, monitor,
                       DEPLOY / "client-mtls-bench1.json5")
    # bench1's telemetry reaches the reader (read-only access works) ...
    assert result["bench_states"] > 10 and result["bench_replies"] >= 1
    assert result["intruder_matched"]  # its puts did leave its session
    # ... but the monitor certificate can neither write nor impersonate the bench
    assert result["intruder_samples_seen"] == 0
    assert result["fake_replies"] == 0


def test_without_acl_the_same_put_gets_through(pki: Path) -> None:
    """Control: the probe does detect a put when the policy is not there
    (plain TLS router, same clients)."""
    text = (DEPLOY / "router-mtls-acl.json5").read_text()
    start = text.index("  access_control: {")
    open_router = pki / "router-mtls-open.json5"
    open_router.write_text(text[:start] + "}\n")
    monitor = DEPLOY / "client-mtls-monitor.json5"
    result = _run_case(pki, str(open_router), monitor, monitor,
                       DEPLOY / "client-mtls-bench1.json5")
    assert result["intruder_matched"]
    assert result["intruder_samples_seen"] > 0
    assert result["fake_replies"] >= 1


def test_mtls_refuses_clients_without_a_valid_certificate(pki: Path) -> None:
    import zenoh

    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = start_router(endpoint, DEPLOY / "router-mtls-acl.json5", cwd=pki)
    try:
        no_cert = {"transport/link/tls/root_ca_certificate": str(pki / "certs" / "ca.pem")}
        with pytest.raises(zenoh.ZError):
            open_client(endpoint, extra=no_cert).close()
        foreign = {**no_cert, "transport/link/tls/enable_mtls": True,
                   "transport/link/tls/connect_certificate":
                       str(pki / "other" / "certs" / "bench1.pem"),
                   "transport/link/tls/connect_private_key":
                       str(pki / "other" / "certs" / "bench1-key.pem")}
        with pytest.raises(zenoh.ZError):
            open_client(endpoint, extra=foreign).close()
        good = open_client(endpoint, DEPLOY / "client-mtls-monitor.json5", {})
        good.close()
    finally:
        router.stop()


def test_usrpwd_tls_acl_refuses_put_from_other_user(pki: Path) -> None:
    users = _users(pki)
    bench = _client_config(pki, "client-usrpwd-bench1.json5", users["bench1"])
    monitor = _client_config(pki, "client-usrpwd-monitor.json5", users["monitor"])
    result = _run_case(pki, "router-usrpwd-tls.json5", monitor, monitor, bench)
    assert result["bench_states"] > 10 and result["bench_replies"] >= 1
    assert result["intruder_matched"]  # its puts did leave its session
    assert result["intruder_samples_seen"] == 0
    assert result["fake_replies"] == 0


def test_usrpwd_refuses_wrong_password_and_unknown_user(pki: Path) -> None:
    import zenoh

    users = _users(pki)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = start_router(endpoint, DEPLOY / "router-usrpwd-tls.json5", cwd=pki)
    try:
        monitor = _client_config(pki, "client-usrpwd-monitor.json5", users["monitor"])
        with pytest.raises(zenoh.ZError):
            open_client(endpoint, monitor,
                        {"transport/auth/usrpwd/password": "wrong-" + users["monitor"]}).close()
        with pytest.raises(zenoh.ZError):
            open_client(endpoint, monitor, {"transport/auth/usrpwd/user": "nobody"}).close()
        open_client(endpoint, monitor).close()
    finally:
        router.stop()
