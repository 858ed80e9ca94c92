"""A router mesh for swarms spanning hosts: each "host" is a Linux network namespace joined to
the other by a veth pair, with its own ``swarm router``; the two routers connect to each other
(Zenoh router to router) and each serves the nodes of its host.

The world, coordinator, recorder and agents 0-1 run on host A, agents 2-3 on host B: the
lockstep run must equal ``swarm simulate`` bit for bit. The extra hop is measured as a
ping-pong round trip from host B to a pong on host A, once through A's router only and once
through B's router and then A's.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytestmark = pytest.mark.netns

HERE = Path(__file__).resolve().parent
PORT = 7447
# 20 s of sim time with r_beta = 250 m: robots 0-2 sense an obstacle from the first tick, so
# the coordinator's r_k (and the agents' repulsion) cross the mesh every tick, not only the
# states and commands
DURATION = "20"
SENSING = ("--set", "controller.r_beta=250.0")


@dataclass
class Hosts:
    """Two namespaces ``a`` and ``b``, 10.213.0.1 and 10.213.0.2 on a veth pair."""

    a: str
    b: str
    addr: dict[str, str]
    procs: list[subprocess.Popen] = field(default_factory=list)

    def start(
        self, host: str, *cmd: str, log: Path, env: dict[str, str] | None = None
    ) -> subprocess.Popen:
        with log.open("w") as out:
            proc = subprocess.Popen(
                ["ip", "netns", "exec", getattr(self, host), *cmd],
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env={**os.environ, **(env or {})},
            )
        self.procs.append(proc)
        return proc

    def endpoint(self, host: str) -> str:
        return f"tcp/{self.addr[host]}:{PORT}"

    def wait_router(self, host: str, via: str | None = None) -> None:
        """A client session from ``via`` (default: the router's own host) to the router."""
        check = subprocess.run(
            [
                "ip",
                "netns",
                "exec",
                getattr(self, via or host),
                sys.executable,
                "-m",
                "swarm.cli",
                "healthcheck",
                "router",
                "--connect",
                self.endpoint(host),
                "--timeout",
                "30",
            ],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert check.returncode == 0, check.stdout + check.stderr


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=30)


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 for network namespaces")
    tag = uuid.uuid4().hex[:6]
    made = Hosts(f"swarm-a-{tag}", f"swarm-b-{tag}", {"a": "10.213.0.1", "b": "10.213.0.2"})
    created: list[str] = []
    try:
        for ns in (made.a, made.b):
            ip("netns", "add", ns)
            created.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        ip(
            "link",
            "add",
            f"va{tag}",
            "netns",
            made.a,
            "type",
            "veth",
            "peer",
            "name",
            f"vb{tag}",
            "netns",
            made.b,
        )
        for host, ns in (("a", made.a), ("b", made.b)):
            ip("-n", ns, "addr", "add", f"{made.addr[host]}/24", "dev", f"v{host}{tag}")
            ip("-n", ns, "link", "set", f"v{host}{tag}", "up")
        yield made
    finally:
        # Every process first (a namespace with a process in it outlives `ip netns del`), and
        # nothing here may raise before the namespaces are deleted.
        stop(made.procs)
        for ns in created:  # deleting a namespace deletes its end of the veth pair, and so both
            subprocess.run(["ip", "netns", "del", ns], check=False, timeout=30)
    left = set(created) & namespaces()
    assert not left, f"network namespaces left behind: {sorted(left)}"


def stop(procs: list[subprocess.Popen]) -> None:
    """SIGTERM to each process group, SIGKILL to any still there after 10 s."""
    for proc in procs:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


def namespaces() -> set[str]:
    listed = subprocess.run(
        ["ip", "netns", "list"], capture_output=True, text=True, timeout=30, check=False
    )
    return {line.split()[0] for line in listed.stdout.splitlines() if line.strip()}


def start_mesh(hosts: Hosts, logs: Path) -> None:
    swarm = (sys.executable, "-m", "swarm.cli")
    hosts.start("a", *swarm, "router", "--listen", hosts.endpoint("a"), log=logs / "router-a.log")
    hosts.start(
        "b",
        *swarm,
        "router",
        "--listen",
        hosts.endpoint("b"),
        "--connect",
        hosts.endpoint("a"),
        log=logs / "router-b.log",
    )
    hosts.wait_router("a")
    hosts.wait_router("b")


@pytest.mark.timeout(600)
def test_agents_split_over_two_routers_run_in_lockstep(hosts: Hosts, tmp_path: Path) -> None:
    start_mesh(hosts, tmp_path)
    swarm = (sys.executable, "-m", "swarm.cli")
    trace, run = tmp_path / "mesh.mcap", f"mesh-{uuid.uuid4().hex[:6]}"
    net = {"SWARM_RUN": run}  # the run id from the environment, as in the containers
    on = {"a": ("--connect", hosts.endpoint("a")), "b": ("--connect", hosts.endpoint("b"))}
    world = hosts.start(
        "a",
        *swarm,
        "world",
        "paper-fig5",
        "--duration",
        DURATION,
        *SENSING,
        *on["a"],
        log=tmp_path / "world.log",
        env=net,
    )
    hosts.start("a", *swarm, "coordinator", *on["a"], log=tmp_path / "coordinator.log", env=net)
    recorder = hosts.start(
        "a", *swarm, "record", "-o", str(trace), *on["a"], log=tmp_path / "recorder.log", env=net
    )
    agents = [
        hosts.start(
            host,
            *swarm,
            "agent",
            "--id",
            str(i),
            *on[host],
            log=tmp_path / f"agent-{i}.log",
            env=net,
        )
        for i, host in enumerate("aabb")
    ]
    codes = [p.wait(timeout=400) for p in (world, recorder, *agents)]
    logs = {p.name: p.read_text()[-2000:] for p in tmp_path.glob("*.log")}
    assert codes == [0] * 6, logs
    print("\n" + next(line for line in logs["world.log"].splitlines() if "ticks/s" in line))

    reference = tmp_path / "reference.mcap"
    subprocess.run(
        [
            *swarm,
            "simulate",
            "paper-fig5",
            "--duration",
            DURATION,
            *SENSING,
            "-o",
            str(reference),
            "--no-progress",
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    compared = subprocess.run(
        [*swarm, "compare", str(reference), str(trace)], capture_output=True, text=True, timeout=120
    )
    assert "runs are identical" in compared.stdout, compared.stdout + compared.stderr


def round_trips(hosts: Hosts, router: str, tmp_path: Path) -> list[float]:
    """Round trips from host B, connected to ``router``, to the pong on host A."""
    ping = subprocess.run(
        [
            "ip",
            "netns",
            "exec",
            hosts.b,
            sys.executable,
            str(HERE / "mesh_pingpong.py"),
            "ping",
            "--connect",
            hosts.endpoint(router),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert ping.returncode == 0, ping.stderr
    return json.loads(ping.stdout)


@pytest.mark.timeout(300)
def test_extra_router_hop_latency(hosts: Hosts, tmp_path: Path) -> None:
    start_mesh(hosts, tmp_path)
    hosts.start(
        "a",
        sys.executable,
        str(HERE / "mesh_pingpong.py"),
        "pong",
        "--connect",
        hosts.endpoint("a"),
        log=tmp_path / "pong.log",
    )
    # Alternate the two paths, so a drift of the machine's speed hits both alike.
    one: list[float] = []
    two: list[float] = []
    for _ in range(3):
        one += round_trips(hosts, "a", tmp_path)  # B -> router A -> pong
        two += round_trips(hosts, "b", tmp_path)  # B -> router B -> router A -> pong
    one_us, two_us = statistics.median(one), statistics.median(two)
    print(
        f"\nround trip B->A, median of {len(one)}: through one router {one_us:.0f} us, "
        f"through two {two_us:.0f} us; the extra router hop costs {two_us - one_us:.0f} us "
        f"per round trip (p90 {pct(one, 0.9):.0f} / {pct(two, 0.9):.0f} us)"
    )
    # every ping answered on both paths; the figures are printed, not asserted (a loaded
    # machine may reorder them: docs/performance.md has them measured on a quiet one)
    assert len(one) == len(two) > 0 and min(one) > 0 and min(two) > 0, (one, two)


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]
