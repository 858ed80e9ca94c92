"""The secure profile (swarm/transport/security.py) with real Zenoh sessions: mTLS, router ACL.

Every session is on loopback with multicast scouting off and a free port per test.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import stat
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from swarm.transport import security
from swarm.wire.keys import Keys
from tests.processes import free_port

RUN = "sec"
ROBOTS = 6
KEYS = Keys(RUN)
CONNECT_TIMEOUT_MS = 1500
# How long past its connect timeout a refused client may take to give up on a loaded machine;
# one that retried for ever would still fail the check.
GIVE_UP_ALLOWANCE_S = 10.0
SETTLE_S = 0.4  # declarations reach the router and the other clients


def base_config(mode: str, *, connect: tuple[str, ...] = (), listen: tuple[str, ...] = ()) -> Any:
    """What swarm.transport.session.zenoh_config sets that matters here, without importing it."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("transport/shared_memory/enabled", "false")
    if mode == "client":
        config.insert_json5("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))
    return config


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("certs")
    security.make_certificates(directory, ROBOTS)
    return directory


@pytest.fixture(scope="module")
def other_certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A second, unrelated development CA with its own node certificates."""
    directory = tmp_path_factory.mktemp("other")
    security.make_certificates(directory, ROBOTS)
    return directory


@pytest.fixture
def router(certs: Path) -> Iterator[str]:
    """A router in router mode with mTLS and the run's ACL; yields its tcp endpoint."""
    port = free_port()
    config = security.tls_config(
        base_config("router", listen=(f"tcp/127.0.0.1:{port}",)), certs, "router"
    )
    config.insert_json5("access_control", json.dumps(security.router_acl(RUN, ROBOTS)))
    session = zenoh.open(config)
    try:
        yield f"tcp/127.0.0.1:{port}"
    finally:
        session.close()


@pytest.fixture
def client(certs: Path, router: str) -> Iterator[Callable[[str], Any]]:
    """Opens a client session with a member's own certificate; all closed at the end."""
    opened: list[Any] = []

    def open_as(member: str) -> Any:
        config = security.tls_config(base_config("client", connect=(router,)), certs, member)
        session = zenoh.open(config)
        opened.append(session)
        return session

    yield open_as
    for session in reversed(opened):
        session.close()


def collect(session: Any, key_expr: str) -> tuple[list[tuple[str, bytes]], Any]:
    got: list[tuple[str, bytes]] = []
    sub = session.declare_subscriber(
        key_expr, lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
    )
    return got, sub


def wait_for(predicate: Callable[[], bool], timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


# -- certificates, no Zenoh ------------------------------------------------------------------


@pytest.mark.timeout(60)
def test_make_certificates_writes_every_node_with_private_keys(certs: Path) -> None:
    for name in security.members(ROBOTS):
        checked = security.check_certificates(certs, name)
        assert checked.files.common_name == name
        assert stat.S_IMODE(checked.files.private_key.stat().st_mode) == 0o600
        cert = x509.load_pem_x509_certificate(checked.files.certificate.read_bytes())
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "localhost" in sans.get_values_for_type(x509.DNSName)
        assert {str(a) for a in sans.get_values_for_type(x509.IPAddress)} >= {"127.0.0.1"}
    assert stat.S_IMODE((certs / security.CA_KEY).stat().st_mode) == 0o600
    assert security.check_certificates(certs, "agent/4").robot == 4
    assert security.check_certificates(certs, "world").robot is None
    assert security.robot_of_common_name("agent-12") == 12
    assert security.robot_of_common_name("agent-012") is None


@pytest.mark.timeout(60)
def test_extra_names_and_an_organisations_ca(tmp_path: Path, certs: Path) -> None:
    org = security.CertificateAuthority(certs / security.CA_CERT, certs / security.CA_KEY)
    out = tmp_path / "site"
    made = security.make_certificates(out, 1, ca=org, extra_names=("router", "10.0.0.7"))
    assert not (out / security.CA_KEY).exists()  # the organisation's key is never copied
    assert (out / security.CA_CERT).read_bytes() == (certs / security.CA_CERT).read_bytes()
    assert made.common_names == ("world", "coordinator", "recorder", "router", "agent-0")
    cert = x509.load_pem_x509_certificate((out / "router.pem").read_bytes())
    sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "router" in sans.get_values_for_type(x509.DNSName)
    assert "10.0.0.7" in {str(a) for a in sans.get_values_for_type(x509.IPAddress)}
    security.check_certificates(out, "router")


@pytest.mark.timeout(60)
def test_rotation_keeps_the_ca_and_replaces_the_key(tmp_path: Path) -> None:
    security.make_certificates(tmp_path, 1)
    ca_before = (tmp_path / security.CA_CERT).read_bytes()
    key_before = (tmp_path / "agent-0-key.pem").read_bytes()
    security.make_certificates(tmp_path, 1, names=("agent/0",))
    assert (tmp_path / security.CA_CERT).read_bytes() == ca_before
    assert (tmp_path / "agent-0-key.pem").read_bytes() != key_before
    security.check_certificates(tmp_path, "agent-0")


def _reissue(directory: Path, name: str, *, start: dt.datetime, end: dt.datetime) -> None:
    ca = security.CertificateAuthority(directory / security.CA_CERT, directory / security.CA_KEY)
    ca_cert = x509.load_pem_x509_certificate(ca.certificate.read_bytes())
    ca_key = serialization.load_pem_private_key(ca.private_key.read_bytes(), None)
    cert, key = security.issue_certificate(ca_cert, ca_key, name, not_before=start, not_after=end)  # type: ignore[arg-type]
    files = security.node_files(directory, name)
    files.certificate.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    files.private_key.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    files.private_key.chmod(0o600)


@pytest.mark.timeout(60)
def test_check_certificates_names_the_file_and_the_reason(
    tmp_path: Path, other_certs: Path
) -> None:
    security.make_certificates(tmp_path, 2)
    now = dt.datetime.now(dt.UTC)

    def error(member: str, **kwargs: Any) -> str:
        with pytest.raises(security.CertificateError) as info:
            security.check_certificates(tmp_path, member, **kwargs)
        assert isinstance(info.value, ValueError)
        text = str(info.value)
        assert "\n" not in text
        return text

    _reissue(tmp_path, "agent-0", start=now - dt.timedelta(days=10), end=now - dt.timedelta(days=1))
    assert error("agent/0").startswith(f"{tmp_path / 'agent-0.pem'}: expired on ")
    _reissue(tmp_path, "agent-0", start=now + dt.timedelta(days=1), end=now + dt.timedelta(days=9))
    assert "agent-0.pem: not valid yet" in error("agent/0")
    # a certificate of another CA
    for suffix in (".pem", "-key.pem"):
        (tmp_path / f"agent-1{suffix}").write_bytes((other_certs / f"agent-1{suffix}").read_bytes())
    assert "agent-1.pem: not signed by the CA in" in error("agent/1")
    # a key that is not the certificate's
    (tmp_path / "world-key.pem").write_bytes((tmp_path / "coordinator-key.pem").read_bytes())
    assert error("world").endswith("world-key.pem: does not match " + str(tmp_path / "world.pem"))
    # a certificate under another node's name
    (tmp_path / "recorder.pem").write_bytes((tmp_path / "router.pem").read_bytes())
    assert "common name router is not recorder" in error("recorder")
    # a key others can read
    (tmp_path / "router-key.pem").chmod(0o644)
    assert "router-key.pem: readable by others (mode 0644)" in error("router")
    security.check_certificates(tmp_path, "router", strict_permissions=False)
    # missing files
    (tmp_path / "coordinator.pem").unlink()
    assert error("coordinator") == f"{tmp_path / 'coordinator.pem'}: no such file"
    assert "no such file" in error("agent/7")
    with pytest.raises(security.CertificateError, match=r"ca\.pem: no such file"):
        security.check_certificates(tmp_path / "elsewhere", "world")
    with pytest.raises(security.CertificateError):
        security.tls_config(base_config("client"), tmp_path, "agent/0")  # checks first


@pytest.mark.timeout(60)
def test_tls_config_keys_and_endpoints(certs: Path) -> None:
    inserts = security.tls_config(
        {"connect/endpoints": ["tcp/127.0.0.1:7447"], "mode": "client"}, certs, "agent/2"
    )
    assert inserts["connect/endpoints"] == ["tls/127.0.0.1:7447"]
    assert inserts["transport/link/tls/enable_mtls"] is True
    assert inserts["transport/link/tls/connect_certificate"] == str(certs / "agent-2.pem")
    assert inserts["transport/link/tls/connect_private_key"] == str(certs / "agent-2-key.pem")
    assert inserts["transport/link/tls/root_ca_certificate"] == str(certs / "ca.pem")
    assert inserts["transport/link/protocols"] == ["tls"]
    assert inserts["mode"] == "client"
    config = security.tls_config(base_config("client", connect=("tcp/h:1",)), certs, "world")
    assert json.loads(config.get_json("connect/endpoints")) == ["tls/h:1"]
    with pytest.raises(ValueError, match="tcp/tls only"):
        security.tls_endpoint("udp/127.0.0.1:7447")


@pytest.mark.timeout(60)
def test_router_acl_is_default_deny_with_one_subject_per_node() -> None:
    acl = security.router_acl(RUN, 3)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    names = {s["cert_common_names"][0] for s in acl["subjects"]}
    assert names == {"world", "coordinator", "recorder", "agent-0", "agent-1", "agent-2"}
    puts = {
        key
        for rule in acl["rules"]
        if "put" in rule["messages"] and rule["flows"] == ["ingress"] and "agent-1" in rule["id"]
        for key in rule["key_exprs"]
    }
    assert puts == {"swarm/sec/agent/1/**"}
    rule_ids = {r["id"] for r in acl["rules"]}
    assert len(rule_ids) == len(acl["rules"])
    assert all(set(p["rules"]) <= rule_ids for p in acl["policies"])


# -- real sessions ---------------------------------------------------------------------------


@pytest.mark.timeout(60)
def test_valid_clients_exchange_messages_queries_and_tokens(client: Callable[[str], Any]) -> None:
    world, agent, recorder = client("world"), client("agent/2"), client("recorder")
    everything, _s0 = collect(recorder, KEYS.all())
    commands, _s1 = collect(world, f"{KEYS.prefix}/agent/*/command")
    states, _s2 = collect(agent, KEYS.state())
    _q = world.declare_queryable(KEYS.config(), lambda q: q.reply(KEYS.config(), b"config"))
    tokens: list[str] = []
    _l = world.liveliness().declare_subscriber(
        KEYS.alive_all(), lambda s: tokens.append(str(s.key_expr)), history=True
    )
    time.sleep(SETTLE_S)
    _t = agent.liveliness().declare_token(KEYS.alive("agent/2"))
    agent.put(KEYS.command(2), b"u")
    world.put(KEYS.state(), b"p")
    assert wait_for(
        lambda: commands == [(KEYS.command(2), b"u")] and states == [(KEYS.state(), b"p")]
    )
    assert wait_for(lambda: sorted(everything) == [(KEYS.command(2), b"u"), (KEYS.state(), b"p")])
    _q2 = world.declare_queryable(KEYS.slots(), lambda q: q.reply(KEYS.slots(), b"slot 2"))
    time.sleep(SETTLE_S)
    for asker, key, body in ((agent, KEYS.config(), b"config"), (agent, KEYS.slots(), b"slot 2"),
                             (recorder, KEYS.config(), b"config")):  # fmt: skip
        replies = list(asker.get(key, timeout=2.0))
        assert [r.ok.payload.to_bytes() for r in replies if r.ok is not None] == [body]
    denied = list(recorder.get(KEYS.slots(), timeout=0.5))  # only agents claim slots
    assert [r.ok for r in denied if r.ok is not None] == []
    assert wait_for(lambda: tokens == [KEYS.alive("agent/2")])


@pytest.mark.timeout(60)
def test_agent_cannot_publish_under_other_nodes_keys(client: Callable[[str], Any]) -> None:
    world, agent5, coordinator = client("world"), client("agent/5"), client("coordinator")
    intruder = client("agent/3")
    commands, _s1 = collect(world, f"{KEYS.prefix}/agent/*/command")
    agent5_heard, _s2 = collect(agent5, f"{KEYS.prefix}/**")  # denied beyond its own keys
    agent5_state, _s3 = collect(agent5, KEYS.state())
    agent5_rk, _s4 = collect(agent5, KEYS.rk())
    repulsions, _s5 = collect(coordinator, f"{KEYS.prefix}/agent/*/repulsion")
    tokens: list[str] = []
    _l = world.liveliness().declare_subscriber(
        KEYS.alive_all(), lambda s: tokens.append(str(s.key_expr)), history=True
    )
    time.sleep(SETTLE_S)
    _t1 = intruder.liveliness().declare_token(KEYS.alive("agent/5"))  # another robot's token
    _t2 = intruder.liveliness().declare_token(KEYS.alive("agent/3"))
    for key in (KEYS.command(5), KEYS.state(), KEYS.rk(), KEYS.repulsion(5)):
        intruder.put(key, b"forged")
    intruder.put(KEYS.command(3), b"own")  # last: once it arrives, the forged ones had time
    assert wait_for(lambda: commands == [(KEYS.command(3), b"own")])
    time.sleep(0.2)
    assert commands == [(KEYS.command(3), b"own")]
    assert agent5_state == [] and agent5_rk == [] and agent5_heard == [] and repulsions == []
    assert tokens == [KEYS.alive("agent/3")]


@pytest.mark.timeout(60)
def test_agent_cannot_read_another_robots_sensing(client: Callable[[str], Any]) -> None:
    world, agent1, agent3 = client("world"), client("agent/1"), client("agent/3")
    own, _s1 = collect(agent1, KEYS.sensing(1))
    snooped, _s2 = collect(agent3, KEYS.sensing(1))
    time.sleep(SETTLE_S)
    world.put(KEYS.sensing(1), b"obstacles of robot 1")
    assert wait_for(lambda: len(own) == 1)
    time.sleep(0.2)
    assert snooped == []


def _attempt(config: Any) -> tuple[float, str | None]:
    started = time.monotonic()
    try:
        zenoh.open(config).close()
    except zenoh.ZError as exc:
        return time.monotonic() - started, str(exc)
    return time.monotonic() - started, None


def _client_config(router: str, inserts: dict[str, Any]) -> Any:
    config = base_config("client", connect=(security.tls_endpoint(router),))
    for key, value in inserts.items():
        config.insert_json5(key, json.dumps(value))
    return config


@pytest.mark.timeout(60)
@pytest.mark.parametrize("case", ["no certificate", "certificate without enable_mtls", "plain tcp"])
def test_client_without_a_certificate_cannot_connect(certs: Path, router: str, case: str) -> None:
    tls = "transport/link/tls"
    inserts: dict[str, Any] = {f"{tls}/root_ca_certificate": str(certs / "ca.pem")}
    if case == "certificate without enable_mtls":
        inserts[f"{tls}/connect_certificate"] = str(certs / "agent-0.pem")
        inserts[f"{tls}/connect_private_key"] = str(certs / "agent-0-key.pem")
    config = (
        base_config("client", connect=(router,))
        if case == "plain tcp"
        else _client_config(router, inserts)
    )
    elapsed, error = _attempt(config)
    assert error is not None, f"{case}: a client connected"
    assert "\n" not in error and "Unable to connect" in error
    assert elapsed < CONNECT_TIMEOUT_MS / 1000 + GIVE_UP_ALLOWANCE_S


@pytest.mark.timeout(60)
@pytest.mark.parametrize("trusts", ["our CA", "its own CA"])
def test_client_with_another_cas_certificate_cannot_connect(
    certs: Path, other_certs: Path, router: str, trusts: str
) -> None:
    inserts = security.tls_inserts(other_certs, "agent/0")
    if trusts == "our CA":
        inserts["transport/link/tls/root_ca_certificate"] = str(certs / "ca.pem")
    elapsed, error = _attempt(_client_config(router, inserts))
    assert error is not None and "\n" not in error
    assert elapsed < CONNECT_TIMEOUT_MS / 1000 + GIVE_UP_ALLOWANCE_S


ROUTER_SCRIPT = """
import json, sys, time, zenoh
from swarm.transport import security
zenoh.init_log_from_env_or(security.ACL_LOG_FILTER)
directory, port = sys.argv[1], sys.argv[2]
config = zenoh.Config()
for key, value in [("mode", "router"), ("scouting/multicast/enabled", False),
                   ("listen/endpoints", [f"tcp/127.0.0.1:{port}"])]:
    config.insert_json5(key, json.dumps(value))
security.tls_config(config, directory, "router")
config.insert_json5("access_control", json.dumps(security.router_acl("sec", 6)))
session = zenoh.open(config)
print("ready", flush=True)
sys.stdin.read()
session.close()
"""


@pytest.mark.timeout(60)
def test_denied_publication_is_logged_by_the_router(certs: Path) -> None:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
    proc = subprocess.Popen(
        [sys.executable, "-c", ROUTER_SCRIPT, str(certs), str(port)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,  # zenoh's log goes to stdout, not stderr
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    early: list[str] = []
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.strip() == "ready":
                break
            early.append(line)
        router = f"tcp/127.0.0.1:{port}"
        world = zenoh.open(
            security.tls_config(base_config("client", connect=(router,)), certs, "world")
        )
        intruder = zenoh.open(
            security.tls_config(base_config("client", connect=(router,)), certs, "agent/3")
        )
        _sub = world.declare_subscriber(KEYS.state(), lambda s: None)
        time.sleep(SETTLE_S)
        intruder.put(KEYS.state(), b"forged")
        time.sleep(SETTLE_S)
        intruder.close()
        world.close()
    finally:
        out, _ = proc.communicate("", timeout=20)
    err = "".join(early) + out
    lines = [re.sub(r"\x1b\[[0-9;]*m", "", line) for line in err.splitlines()]  # no colours
    denied = [line for line in lines if "is unauthorized to Put (ingress)" in line]
    assert any(
        " TRACE " in line
        and "CertCommonName(agent-3)" in line
        and line.endswith(f"on {KEYS.state()}")
        for line in denied
    ), err[-2000:]


# -- swarm certs -----------------------------------------------------------------------------


@pytest.mark.timeout(60)
def test_swarm_certs_makes_a_checked_directory_with_private_keys(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from swarm.cli.main import main as cli_main

    assert cli_main(["certs", str(tmp_path / "c"), "--robots", "2"]) == 0
    for name in security.members(2):
        checked = security.check_certificates(tmp_path / "c", name)
        assert stat.S_IMODE(checked.files.private_key.stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "c" / security.CA_KEY).stat().st_mode) == 0o600
    assert cli_main(["certs", str(tmp_path / "c"), "--robots", "0"]) == 2
    assert "--robots 0" in capsys.readouterr().err
