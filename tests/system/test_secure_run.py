"""The secure profile with real processes: the CLI's errors, refused nodes, an intruder
holding a real robot's certificate during ``swarm run --secure``, and a full secure run
against the reference.

Every process is on loopback, in its own process group (killed as a group at the end), with
its own run id and port.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from swarm.transport import security
from tests.processes import free_port

SWARM = [sys.executable, "-m", "swarm.cli"]


def start(args: list[str], cwd: Path, **kwargs: object) -> subprocess.Popen[str]:
    return subprocess.Popen(
        args, cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True, **kwargs,  # type: ignore[call-overload]
    )  # fmt: skip


def stop(proc: subprocess.Popen[str]) -> str:
    """End ``proc``'s process group (if still running) and return its output."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
    return out


def finish(proc: subprocess.Popen[str], timeout: float) -> tuple[int, str]:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        out = stop(proc)
        pytest.fail(f"{proc.args} did not end in {timeout} s:\n{out[-3000:]}")
    return proc.returncode, out


def swarm(args: list[str], cwd: Path, timeout: float = 60.0) -> tuple[int, str, float]:
    started = time.monotonic()
    status, out = finish(start([*SWARM, *args], cwd), timeout)
    return status, out, time.monotonic() - started


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("certs")
    status, out, _ = swarm(["certs", str(directory), "--robots", "6"], directory)
    assert status == 0, out
    return directory


@pytest.fixture(scope="module")
def other_certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Another development CA, consistent in itself: it passes every local check."""
    directory = tmp_path_factory.mktemp("other")
    security.make_certificates(directory, 6)
    return directory


@contextlib.contextmanager
def secure_router(certs: Path, cwd: Path, run: str, robots: int) -> Iterator[str]:
    port = free_port()
    proc = start(
        [*SWARM, "router", "--secure", str(certs), "--run-id", run, f"--robots={robots}",
         f"--listen=tcp/127.0.0.1:{port}"], cwd,
    )  # fmt: skip
    assert proc.stdout is not None
    for line in proc.stdout:  # its ready line (the router's own, not a sleep)
        if line.startswith("router listening on"):
            break
    else:
        pytest.fail(stop(proc))
    try:
        yield f"tcp/127.0.0.1:{port}"
    finally:
        stop(proc)


def _copy(src: Path, dst: Path, names: list[str]) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for name in names:
        (dst / name).write_bytes((src / name).read_bytes())
        (dst / name).chmod(0o600 if name.endswith("-key.pem") else 0o644)


def _expired(certs: Path, out: Path, name: str) -> None:
    """``out`` holds ``certs``'s CA and ``name``'s certificate, expired yesterday."""
    _copy(certs, out, [security.CA_CERT, security.CA_KEY])
    ca_cert = x509.load_pem_x509_certificate((certs / security.CA_CERT).read_bytes())
    ca_key = serialization.load_pem_private_key((certs / security.CA_KEY).read_bytes(), None)
    now = dt.datetime.now(dt.UTC)
    cert, key = security.issue_certificate(
        ca_cert, ca_key, name, not_before=now - dt.timedelta(days=9),  # type: ignore[arg-type]
        not_after=now - dt.timedelta(days=1),
    )  # fmt: skip
    (out / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_pem = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )  # fmt: skip
    (out / f"{name}-key.pem").write_bytes(key_pem)
    (out / f"{name}-key.pem").chmod(0o600)


# -- errors: one line naming the file and the reason, exit 2, before any connection ---------


@pytest.mark.timeout(120)
@pytest.mark.parametrize("case", ["missing", "expired", "another CA's"])
@pytest.mark.parametrize("node", ["agent", "world", "router"])
def test_a_bad_certificate_is_one_line_and_exit_2_at_once(
    certs: Path, other_certs: Path, tmp_path: Path, case: str, node: str
) -> None:
    name = "agent-2" if node == "agent" else node
    bad = tmp_path / "bad"
    if case == "missing":
        _copy(certs, bad, [security.CA_CERT])
    elif case == "expired":
        _expired(certs, bad, name)
    else:  # this CA's ca.pem, the node's pair from another CA
        _copy(certs, bad, [security.CA_CERT])
        _copy(other_certs, bad, [f"{name}.pem", f"{name}-key.pem"])
    # Nothing listens there: a node that tried to connect before it checked its certificates
    # would fail with a connection error, after its connect timeout, not with this line.
    where = f"tcp/127.0.0.1:{free_port()}"
    args = {
        "agent": ["agent", "--run", "sec1", "--cert", name, f"--connect={where}"],
        "world": ["world", "paper-fig5", "--run", "sec1", f"--connect={where}"],
        "router": ["router", "--run-id", "sec1", "--robots", "4", f"--listen={where}"],
    }[node]
    status, out, _ = swarm([*args, "--secure", str(bad)], tmp_path)
    reason = {"missing": "no such file", "expired": "expired on", "another CA's": "not signed by"}
    assert status == 2, out
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    assert str(bad / f"{name}.pem") in lines[0] and reason[case] in lines[0], out


@pytest.mark.timeout(60)
def test_a_disagreeing_id_is_a_usage_error(certs: Path, tmp_path: Path) -> None:
    status, out, _ = swarm(
        ["agent", "--run", "sec2", "--secure", str(certs), "--cert", "agent-3", "--id", "5"],
        tmp_path,
    )
    assert status == 2 and "--id 5 disagrees with the certificate agent-3" in out, out


@pytest.mark.timeout(60)
@pytest.mark.parametrize("command", [["router"], ["run", "paper-fig5"]])
def test_log_denials_needs_the_secure_profile(tmp_path: Path, command: list[str]) -> None:
    status, out, _ = swarm([*command, "--log-denials"], tmp_path)
    assert status == 2 and "--log-denials: only with --secure" in out, out


# -- refused nodes ---------------------------------------------------------------------------


@pytest.mark.timeout(120)
@pytest.mark.parametrize("case", ["no certificate", "another CA"])
def test_a_node_the_router_refuses_exits_2_with_the_reason(
    certs: Path, other_certs: Path, tmp_path: Path, case: str
) -> None:
    with secure_router(certs, tmp_path, "sec3", 4) as router:
        extra = [] if case == "no certificate" else ["--secure", str(other_certs)]
        # --start-timeout 2: it gives up then, with the reason (a node that retried for ever
        # would meet this test's own limit instead)
        status, out, _ = swarm(
            ["agent", "--run", "sec3", "--id", "1", f"--connect={router}",
             "--start-timeout=2", *extra], tmp_path,
        )  # fmt: skip
    assert status == 2, out
    assert len(out.strip().splitlines()) == 1, out
    assert "cannot open a Zenoh session" in out and "Unable to connect" in out, out
    hint = "then pass --secure DIR" if case == "no certificate" else "the router's CA?"
    assert hint in out, out


# -- an intruder during a secure run, and a full secure run ----------------------------------

INTRUDER = r"""
import json, sys, time
import numpy as np
import zenoh
from swarm.transport import security
from swarm.wire.keys import Keys
from swarm.wire.messages import Command, Header, Rk, State, decode, encode

certs, run, router, wanted = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
keys = Keys(run)
config = zenoh.Config()
for key, value in [("mode", "client"), ("scouting/multicast/enabled", False),
                   ("connect/endpoints", [router]), ("listen/endpoints", []),
                   ("connect/timeout_ms", 60000)]:
    config.insert_json5(key, json.dumps(value))
security.tls_config(config, certs, "agent-3")  # robot 3's own, valid certificate
session = zenoh.open(config)
states = session.declare_subscriber(keys.state(), zenoh.handlers.FifoChannel(1024))
print("intruder up", flush=True)
forged = 0
for sample in states:
    state = decode("state", sample.payload.to_bytes())
    k, t = state.header.tick, state.header.t
    if k < 5:
        continue
    now = time.time_ns()
    session.put(keys.command(5), encode(Command(Header(k, t, "agent/5", now), 5,
                                                np.array([50.0, -50.0]))))
    session.put(keys.state(), encode(State(Header(k + 1, t, "world", now), state.p + 10.0,
                                           state.v, state.target_p, state.target_v,
                                           state.sensed)))
    session.put(keys.rk(), encode(Rk(Header(k, t, "coordinator", now), 1.0, 1.0, 0.0)))
    forged += 1
    if forged == wanted:
        break
print(f"intruder forged {forged} ticks", flush=True)
session.close()
"""


@pytest.mark.timeout(600)
def test_an_intruder_with_robot_3s_certificate_changes_nothing(certs: Path, tmp_path: Path) -> None:
    port = free_port()
    run = "sec-intruder"
    common = ["paper-fig5", "--robots", "6", "--duration", "30", "--secure", str(certs),
              "--no-progress", "--no-analysis"]  # fmt: skip
    intruder = start(
        [sys.executable, "-c", INTRUDER, str(certs), run, f"tcp/127.0.0.1:{port}", "200"],
        tmp_path,
    )
    try:
        status, out, _ = swarm(
            ["run", *common, "--run-id", run, f"--listen=tcp/127.0.0.1:{port}",
             "--log-denials", "-o", "attacked.mcap"], tmp_path, timeout=300,
        )  # fmt: skip
        assert status == 0, out[-3000:]
        said = finish(intruder, 30)[1]
    finally:
        stop(intruder)
    assert "intruder forged 200 ticks" in said, said
    # the router refused each forgery at once: the log names robot 3's certificate and keys
    prefix = f"swarm/{run}"
    for key in (f"{prefix}/agent/5/command", f"{prefix}/world/state", f"{prefix}/coordinator/rk"):
        assert any(
            "CertCommonName(agent-3)" in line
            and "is unauthorized to Put (ingress)" in line
            and line.rstrip().endswith(f"on {key}")
            for line in out.splitlines()
        ), f"no denial of {key} in the router's log"
    status, out, _ = swarm(["run", *common, "-o", "clean.mcap"], tmp_path, timeout=300)
    assert status == 0, out[-3000:]
    status, out, _ = swarm(["compare", "attacked.mcap", "clean.mcap"], tmp_path)
    assert status == 0, out  # deviation 0: no forged command, state or r_k got through


@pytest.mark.timeout(600)
def test_a_full_secure_run_equals_the_reference(tmp_path: Path) -> None:
    status, out, _ = swarm(
        ["run", "paper-fig5", "--secure", "--duration", "60", "--no-progress", "--no-analysis",
         "-o", "secure.mcap"], tmp_path, timeout=400,
    )  # fmt: skip
    assert status == 0, out[-3000:]
    assert "(tls)" in out
    status, out, _ = swarm(
        ["simulate", "paper-fig5", "--duration", "60", "-o", "reference.mcap"], tmp_path
    )
    assert status == 0, out
    status, out, _ = swarm(["compare", "secure.mcap", "reference.mcap"], tmp_path)
    assert status == 0, out
