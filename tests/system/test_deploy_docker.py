"""The container deployment on a real Docker engine: deploy/docker-compose.yml brought up with
docker-compose (agents as scaled identical replicas) and as a Docker Swarm stack.

Each run's trace, written by the recorder container to a bind-mounted directory, must show no
collision and the target reached (``swarm analyze``) and be bit-identical to ``swarm simulate``
with the same settings (``swarm compare``: deviation 0). Afterwards no container, network or
volume of the run is left. Containers killed mid-run (the recorder, an agent, the router) are
restarted by Docker's restart policies and the run completes. ``deploy/ci-docker.sh``
installs Docker and starts an engine if needed and builds the image offline;
``SWARM_SKIP_DOCKER=1`` skips these tests, and any other failure to get an engine fails them
with the reason.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

pytestmark = pytest.mark.docker

REPO = Path(__file__).resolve().parents[2]
COMPOSE_FILE = REPO / "deploy" / "docker-compose.yml"
ZENOHD_FILE = REPO / "deploy" / "docker-compose.zenohd.yml"
# The tag the tests build and run; SWARM_TEST_IMAGE gives another, so that two checkouts
# sharing one engine do not rebuild each other's image under a running test.
IMAGE = os.environ.get("SWARM_TEST_IMAGE", "swarm-formation:ci")
# r_beta = 250 m: robots 0-2 sense an obstacle from the first tick, so each tick carries every
# kind of message (sensing, repulsion, r_k), not only states and commands (deploy's SWARM_SET)
SENSING = ("--set", "controller.r_beta=250.0")


# How long a recorder may go on writing after the world's end: a hang's limit, not a speed.
RECORDER_CATCH_UP_S = 300
# The world's line when a lost agent is back (world/node.py)
REJOINED_AGENT = r"agent/\d+ rejoined at tick (?P<tick>\d+)"


def sh(*cmd: str, timeout: float = 120, check: bool = True, env: dict | None = None) -> str:
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout, env=env, check=False
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(cmd)} exited {proc.returncode}\n"
            f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
        )
    return proc.stdout


def swarm(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "swarm.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.fixture(scope="session")
def image() -> str:
    if os.environ.get("SWARM_SKIP_DOCKER") == "1":
        pytest.skip("SWARM_SKIP_DOCKER=1")
    start = time.monotonic()
    proc = subprocess.run(
        ["bash", str(REPO / "deploy" / "ci-docker.sh"), IMAGE],
        capture_output=True,
        text=True,
        timeout=1200,
        check=False,
    )
    if proc.returncode != 0:
        pytest.fail(f"no Docker engine or image (deploy/ci-docker.sh):\n{proc.stderr[-4000:]}")
    print(f"\nimage {IMAGE} ready in {time.monotonic() - start:.1f} s", file=sys.stderr)
    return IMAGE


def leftovers(label: str) -> dict[str, list[str]]:
    """Containers, networks and volumes still carrying ``label``."""
    listings = {
        "containers": ["ps", "-a", "--format", "{{.Names}}"],
        "networks": ["network", "ls", "--format", "{{.Name}}"],
        "volumes": ["volume", "ls", "--format", "{{.Name}}"],
    }
    return {
        kind: sh("docker", *cmd[:-2], "--filter", f"label={label}", *cmd[-2:]).split()
        for kind, cmd in listings.items()
    }


def check_trace(
    trace: Path, reference_args: list[str], tmp_path: Path, *, target: bool = True
) -> dict:
    """The trace shows no collision and (``target``) the target reached, and equals the
    reference: ``swarm simulate`` with the same settings."""
    assert trace.is_file(), f"no trace at {trace}"
    analyzed = swarm("analyze", "--json", str(trace))
    assert analyzed.returncode == 0, analyzed.stderr
    metrics = json.loads(analyzed.stdout)
    assert metrics["collisions"] == 0, metrics
    if target:
        assert metrics["time_to_target_s"] is not None, metrics
    reference = tmp_path / "reference.mcap"
    simulated = swarm("simulate", *reference_args, "-o", str(reference), "--no-progress")
    assert simulated.returncode == 0, simulated.stderr
    compared = swarm("compare", str(reference), str(trace))
    assert "runs are identical" in compared.stdout, compared.stdout + compared.stderr
    assert compared.returncode == 0
    return metrics


class Compose:
    """One docker-compose project of deploy/docker-compose.yml; ``down`` in ``finally``."""

    def __init__(self, image: str, traces: Path, **settings: str) -> None:
        self.project = f"swarmci{uuid.uuid4().hex[:8]}"
        self.env = {
            **os.environ,
            "SWARM_IMAGE": image,
            "SWARM_TRACES": str(traces),
            "COMPOSE_PROJECT_NAME": self.project,
            **settings,
        }

    def __call__(self, *args: str, timeout: float = 300) -> str:
        return sh("docker-compose", "-f", str(COMPOSE_FILE), *args, env=self.env, timeout=timeout)

    def container(self, service: str) -> str:
        (cid,) = self("ps", "-q", service).split()
        return cid

    def exit_code(self, service: str, timeout: float) -> int:
        """Wait for the service's one container to exit (``docker wait``, an event)."""
        return int(sh("docker", "wait", self.container(service), timeout=timeout).strip())

    def down(self) -> None:
        self("down", "--volumes", "--remove-orphans", "--timeout", "20")


@pytest.mark.timeout(1200)  # includes the image (a cold build: packages, debootstrap, wheels)
@pytest.mark.parametrize(
    ("scenario", "robots", "duration", "kill_router"),
    # Short runs in which every kind of message flows from the first tick (SENSING): what a
    # deployment can get wrong shows in the first ticks and in the faults, and that every
    # tick equals `swarm simulate` with the same settings is checked either way (that the
    # reference reaches its targets is tests/system/test_paper_scenarios.py's).
    # paper-fig5 with its router container killed mid-run (deploy/README.md, "When a
    # container dies"): Docker restarts it (``unless-stopped``), every node reconnects by the
    # service's name, lockstep resumes where it stopped, and the run ends equal to the
    # reference. paper-fig9: seven scaled replicas claiming their slots. deploy/README.md,
    # "Tests".
    # The router's kill comes once the trace holds 64 KiB (tens of ticks, flushed at least
    # every second): 2,000 ticks leave well over a second of run after it at any speed.
    [("paper-fig5", 4, "20", True), ("paper-fig9", 7, "10", False)],
    ids=["paper-fig5-router-killed", "paper-fig9"],
)
def test_compose_run_is_lockstep_with_the_reference(
    image: str,
    tmp_path: Path,
    scenario: str,
    robots: int,
    duration: str,
    kill_router: bool,
) -> None:
    traces = tmp_path / "traces"
    traces.mkdir()
    run = f"ci-{scenario}"
    compose = Compose(
        image,
        traces,
        SWARM_SCENARIO=scenario,
        SWARM_RUN=run,
        SWARM_DURATION=duration,
        SWARM_ROBOTS=str(robots),
        SWARM_SET=" ".join(SENSING[1::2]),
    )
    trace = traces / f"{run}.mcap"
    start = time.monotonic()
    try:
        compose("up", "--detach", "--scale", f"agent={robots}")
        if kill_router:
            wait_for_file(trace, 64 * 1024, compose.container("world"), timeout=300)
            router = compose.container("router")
            crash(router)
            killed = time.monotonic()
            wait_for_restart(router, timeout=60)
            back = time.monotonic() - killed
            print(f"\nrouter container running again {back:.1f} s after its kill", file=sys.stderr)
        world = compose.exit_code("world", timeout=600)
        # A recorder that fell behind writes what it queued before it ends, for as long as it
        # still makes progress (issue 29; the world waits for it the peer timeout plus the
        # run's length): CI once saw it still writing 60 s after the world's end.
        recorder = compose.exit_code("recorder", timeout=RECORDER_CATCH_UP_S)
        logs = compose("logs", "--no-color", "world", "recorder")
        assert (world, recorder) == (0, 0), logs[-4000:]
        agents = compose("ps", "-q", "agent").split()
        assert len(agents) == robots
        for cid in agents:
            assert sh("docker", "wait", cid, timeout=60).strip() == "0"
        print(f"\n{scenario}: compose run {time.monotonic() - start:.1f} s", file=sys.stderr)
        print([line for line in logs.splitlines() if "ticks/s" in line], file=sys.stderr)
    finally:
        compose.down()
    assert leftovers(f"com.docker.compose.project={compose.project}") == {
        "containers": [],
        "networks": [],
        "volumes": [],
    }
    metrics = check_trace(
        trace,
        [scenario, "--duration", duration, "--robots", str(robots), *SENSING],
        tmp_path,
        target=False,
    )
    router_faults = [f["kind"] for f in metrics["faults"] if f["node"] == "router"]
    assert router_faults == (["lost", "rejoined"] if kill_router else []), metrics["faults"]


@pytest.mark.timeout(600)
def test_compose_files_validate(image: str) -> None:
    """Both files, and the official-router variant merged over the first, are valid Compose;
    the eclipse/zenoh image itself cannot be pulled here."""
    env = {**os.environ, "SWARM_IMAGE": image}
    merged = sh(
        "docker-compose", "-f", str(COMPOSE_FILE), "-f", str(ZENOHD_FILE), "config", env=env
    )
    assert "eclipse/zenoh" in merged
    assert "endpoint_mode: dnsrr" in sh(
        "docker", "stack", "config", "-c", str(COMPOSE_FILE), env=env
    )


def swarm_state() -> str:
    return sh("docker", "info", "--format", "{{.Swarm.LocalNodeState}}").strip()


def networks() -> set[str]:
    return set(sh("docker", "network", "ls", "--format", "{{.Name}}").split())


# Swarm mode's own network, kept by `swarm leave` (Docker's documentation says so). Removed
# afterwards when the engine lets it go; dockerd 20.10 sometimes keeps a phantom endpoint on
# it ("has active endpoints" with no container attached) until the engine restarts. It is
# harmless (the next `swarm init` reuses it), so it is the one network allowed to stay.
SWARM_BRIDGE = "docker_gwbridge"


@pytest.fixture
def single_node_swarm(image: str) -> Iterator[None]:
    """Swarm mode on this engine for the test; left as it was found (``swarm init`` also
    makes the docker_gwbridge network, which ``swarm leave`` keeps)."""
    before, nets = swarm_state(), networks()
    if before == "inactive":
        sh(
            "docker", "swarm", "init", "--advertise-addr", "127.0.0.1",
            "--listen-addr", "127.0.0.1:2377",
        )  # fmt: skip
    elif before != "active":
        pytest.fail(f"swarm mode is {before!r}; expected inactive or active")
    try:
        yield
    finally:
        if before == "inactive":
            sh("docker", "swarm", "leave", "--force")
            for made in networks() - nets:
                sh("docker", "network", "rm", made, check=False)
            assert swarm_state() == "inactive"
            assert networks() - nets <= {SWARM_BRIDGE} and nets <= networks()


@pytest.mark.timeout(600)
def test_stack_run_is_lockstep_with_the_reference(
    image: str, single_node_swarm: None, tmp_path: Path
) -> None:
    traces = tmp_path / "traces"
    traces.mkdir()
    stack = f"swarmci{uuid.uuid4().hex[:8]}"
    run, duration = "ci-stack", "10"  # with SENSING: every kind of message from the first tick
    env = {
        **os.environ,
        "SWARM_IMAGE": image,
        "SWARM_TRACES": str(traces),
        "SWARM_RUN": run,
        "SWARM_SCENARIO": "paper-fig5",
        "SWARM_DURATION": duration,
        "SWARM_ROBOTS": "4",
        "SWARM_SET": " ".join(SENSING[1::2]),
    }
    label = f"com.docker.stack.namespace={stack}"
    start = time.monotonic()
    try:
        sh("docker", "stack", "deploy", "--compose-file", str(COMPOSE_FILE), stack, env=env)
        recorder = wait_for_task_container(f"{stack}_recorder", timeout=180)
        code = int(sh("docker", "wait", recorder, timeout=600).strip())
        logs = subprocess.run(
            ["docker", "service", "logs", "--raw", f"{stack}_world"],
            capture_output=True, text=True, timeout=60, check=False,
        )  # fmt: skip
        logs = logs.stdout + logs.stderr  # the nodes log on stderr
        assert code == 0, logs[-4000:]
        print(f"\nstack run {time.monotonic() - start:.1f} s", file=sys.stderr)
        print([line for line in logs.splitlines() if "ticks/s" in line], file=sys.stderr)
    finally:
        sh("docker", "stack", "rm", stack, check=False)
        wait_gone(label, timeout=120)
    assert leftovers(label) == {"containers": [], "networks": [], "volumes": []}
    check_trace(
        traces / f"{run}.mcap",
        ["paper-fig5", "--duration", duration, "--robots", "4", *SENSING],
        tmp_path,
        target=False,
    )


def wait_for_task_container(service: str, timeout: float) -> str:
    """The container of the service's first task, once the swarm has created it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = sh(
            "docker", "ps", "-aq", "--filter", f"label=com.docker.swarm.service.name={service}"
        ).split()
        if found:
            return found[0]
        time.sleep(0.5)
    raise AssertionError(
        f"no container for {service} after {timeout} s:\n"
        + sh("docker", "service", "ps", "--no-trunc", service, check=False)
    )


def wait_gone(label: str, timeout: float) -> None:
    """``docker stack rm`` returns before its containers and network are gone."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(leftovers(label).values()):
        time.sleep(0.5)


def wait_for_file(path: Path, size: int, container: str, timeout: float) -> None:
    """Until ``path`` holds ``size`` bytes (the recorder flushes at least every second): the
    run is under way. Fails early if ``container`` (the world) has exited meanwhile."""
    deadline = time.monotonic() + timeout
    while not (path.is_file() and path.stat().st_size >= size):
        running = sh("docker", "inspect", "--format", "{{.State.Running}}", container).strip()
        assert running == "true", f"the world exited before {path} held {size} bytes"
        assert time.monotonic() < deadline, f"{path} did not reach {size} bytes in {timeout} s"
        time.sleep(0.2)


def crash(container: str) -> None:
    """SIGKILL to the container's main process from the host, as the OOM killer or a crash
    would end it. Not ``docker kill``: the engine counts that as a manual stop and its restart
    policy then leaves the container down (seen here: Exited (137), never restarted)."""
    pid = sh("docker", "inspect", "--format", "{{.State.Pid}}", container).strip()
    os.kill(int(pid), signal.SIGKILL)


def wait_for_restart(container: str, timeout: float) -> None:
    """Until Docker has restarted ``container`` once (its restart policy) and it runs."""
    deadline = time.monotonic() + timeout
    while True:
        state = sh(
            "docker", "inspect", "--format", "{{.RestartCount}} {{.State.Running}}", container
        ).split()
        if state == ["1", "true"]:
            return
        assert time.monotonic() < deadline, f"{container} not restarted in {timeout} s: {state}"
        time.sleep(0.2)


def wait_for_log(container: str, pattern: str, timeout: float) -> re.Match[str]:
    """The first line of the container's log (stdout and stderr) that matches ``pattern``."""
    deadline = time.monotonic() + timeout
    while True:
        logs = subprocess.run(
            ["docker", "logs", container], capture_output=True, text=True, timeout=60, check=False
        )
        found = re.search(pattern, logs.stdout + logs.stderr)
        if found:
            return found
        assert time.monotonic() < deadline, f"no {pattern!r} in {container}'s log in {timeout} s"
        time.sleep(0.5)


@pytest.mark.timeout(900)
def test_compose_containers_killed_mid_run_rejoin(image: str, tmp_path: Path) -> None:
    """deploy/README.md, "When a container dies": SIGKILL to the recorder,
    then to one agent, mid-run. Docker's restart policy starts each again in the same
    container: the recorder writes ``<trace>.part2.mcap`` and leaves the first file whole, the
    agent claims the free slot and rejoins from the current state, and the run goes on. Once
    it has gone on past the rejoin, the world is stopped (SIGTERM, as ``docker stop`` does):
    it ends the run and every node exits 0. The two parts, joined by ``swarm analyze``, show
    both nodes lost and rejoined, and no collision. (The run is long, 15,000 ticks, so that
    the kills come inside it however fast the machine; the stop makes its wall time that of
    the events.)"""
    traces = tmp_path / "traces"
    traces.mkdir()
    run, duration = "ci-restart", "150"
    compose = Compose(
        image,
        traces,
        SWARM_SCENARIO="paper-fig5",
        SWARM_RUN=run,
        SWARM_DURATION=duration,
        SWARM_ROBOTS="4",
    )
    first, second = traces / f"{run}.mcap", traces / f"{run}.part2.mcap"
    start = time.monotonic()
    try:
        compose("up", "--detach", "--scale", "agent=4")
        world = compose.container("world")
        wait_for_file(first, 64 * 1024, world, timeout=300)
        recorder = compose.container("recorder")
        crash(recorder)
        killed_recorder = time.monotonic()
        wait_for_restart(recorder, timeout=60)
        wait_for_file(second, 64 * 1024, world, timeout=120)
        recorder_back = time.monotonic() - killed_recorder
        agent = compose("ps", "-q", "agent").split()[1]
        crash(agent)
        killed_agent = time.monotonic()
        wait_for_restart(agent, timeout=60)
        agent_back = time.monotonic() - killed_agent
        rejoined = int(wait_for_log(world, REJOINED_AGENT, timeout=120)["tick"])
        # past the rejoin: the second part grows by what the recorder flushes after it
        wait_for_file(second, second.stat().st_size + 256 * 1024, world, timeout=300)
        sh("docker", "kill", "--signal", "TERM", world)
        world_status = compose.exit_code("world", timeout=120)
        recorder_status = int(sh("docker", "wait", recorder, timeout=RECORDER_CATCH_UP_S).strip())
        logs = compose("logs", "--no-color", "world", "recorder", "agent")
        assert (world_status, recorder_status) == (0, 0), logs[-4000:]
        for cid in compose("ps", "-q", "agent").split():
            assert sh("docker", "wait", cid, timeout=60).strip() == "0", logs[-4000:]
        print(
            f"\nrestart run {time.monotonic() - start:.1f} s; recorder container restarted and "
            f"writing part 2 {recorder_back:.1f} s after its kill, agent container running "
            f"again {agent_back:.1f} s after its kill",
            file=sys.stderr,
        )
    finally:
        compose.down()
    analyzed = swarm("analyze", "--json", str(first), str(second))
    assert analyzed.returncode == 0, analyzed.stderr
    metrics = json.loads(analyzed.stdout)
    assert metrics["collisions"] == 0, metrics
    assert [p["part"] for p in metrics["parts"]] == [1, 2], metrics["parts"]
    assert metrics["parts"][0]["first_tick"] == 0  # the first file was not overwritten
    # part 1 ends where its recorder was killed; part 2's recorder closed it at the stop
    assert metrics["parts"][1]["truncated"] is False, metrics["parts"]
    faults = metrics["faults"]
    print(json.dumps(faults, indent=1), file=sys.stderr)
    lost_agents = [f["node"] for f in faults if f["kind"] == "lost" and f["node"] != "recorder"]
    assert len(lost_agents) == 1 and lost_agents[0].startswith("agent/"), faults
    for node in ("recorder", lost_agents[0]):
        (lost,) = [f for f in faults if f["node"] == node and f["kind"] == "lost"]
        (back,) = [f for f in faults if f["node"] == node and f["kind"] == "rejoined"]
        assert back["tick"] > lost["tick"], faults
    assert max(p["last_tick"] for p in metrics["parts"]) > rejoined, metrics["parts"]
