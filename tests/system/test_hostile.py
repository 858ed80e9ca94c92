"""Hostile input against a running lockstep swarm (real processes, real Zenoh on loopback).

A client that is no member of the run puts forged messages on the run's keys while it runs;
every one must be rejected by every node that receives it, counted under its reason in the
trace's tallies, and the run must finish equal to the reference (issue 14).
"""

from __future__ import annotations

import json
import subprocess
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh

from swarm.config.scenario import load_scenario
from swarm.trace.reader import read_run
from swarm.wire.keys import Keys
from swarm.wire.messages import Command, End, Header, Rk, State, decode, encode
from tests.processes import (
    RUN_TIMEOUT_S,
    SWARM,
    free_port,
    max_position_deviation,
    router,
    simulate,
    stop_all,
)

pytestmark = pytest.mark.timeout(240)
ARGS = ["paper-fig5", "--duration", "3"]  # 300 ticks, nobody senses: 4 agents, no rk sent


def client(port: int) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def forged(keys: Keys, tick: int) -> list[tuple[str, bytes]]:
    """What the attacker puts once it has seen the state of ``tick``."""
    n, total = 4, 300
    scenario = load_scenario("paper-fig5", duration=3.0).scenario
    assert scenario.n_robots == n and scenario.n_ticks == total
    p = np.zeros((n, 2))
    world = Header(tick, tick * 0.01, "world", 1)
    return [
        # the run "complete" after 5 ticks: agents, coordinator and recorder refuse it
        (keys.end(), encode(End(Header(4, 0.04, "world", 1), 5, "complete", True))),
        # a state 5 ticks ahead: the agents would wait for it for ever
        (
            keys.state(),
            encode(
                State(
                    Header(tick + 5, 0.0, "world", 1), p, p, p[0], p[0], np.zeros(0, dtype=np.int64)
                )
            ),
        ),
        # a command for a tick the world has not published
        (keys.command(0), encode(Command(Header(250, 2.5, "agent/0", 1), 0, np.ones(2)))),
        # u = 1e300: would put robot 1 1e302 m away
        (
            keys.command(1),
            encode(Command(Header(tick, world.t, "agent/1", 1), 1, np.array([1e300, 0.0]))),
        ),
        # an r_k whose sender field is not the coordinator
        (keys.rk(), encode(Rk(Header(tick, world.t, "agent/1", 1), 19.0, 28.5, 1.0))),
    ]


def run_under_attack(
    tmp_path: Path, name: str, attack: Callable[[zenoh.Session, Keys, int], None]
) -> tuple[Keys, Path]:
    """A lockstep run of ARGS with its own router, while a client that is no member of the
    run calls ``attack(client, keys, tick)`` once, on the first state it sees; the run must
    end with status 0, equal to the reference. Its keys and its trace."""
    port = free_port()
    keys = Keys(f"{name}{port}")
    hub = router(port)
    attacker = client(port)
    trace = tmp_path / "run.mcap"
    attacked = threading.Event()

    def on_state(sample: zenoh.Sample) -> None:
        if attacked.is_set():
            return
        attacked.set()
        state = decode("state", sample.payload.to_bytes())  # the first state it sees
        attack(attacker, keys, state.header.tick)

    sub = attacker.declare_subscriber(keys.state(), on_state)
    try:
        done = subprocess.run(
            [*SWARM, "run", *ARGS, "-o", str(trace), "--run-id", keys.run,
             f"--connect=tcp/127.0.0.1:{port}", "--no-progress", "--no-analysis"],
            capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
        )  # fmt: skip
    finally:
        sub.undeclare()
        attacker.close()
        stop_all([hub])
    assert done.returncode == 0, done.stderr
    assert attacked.is_set()
    reference = simulate(tmp_path / "ref.mcap", ARGS)
    assert max_position_deviation(reference, trace) <= 1e-9
    return keys, trace


def test_forged_messages_are_rejected_and_the_run_equals_the_reference(tmp_path: Path) -> None:
    def put_forged(attacker: zenoh.Session, keys: Keys, tick: int) -> None:
        for key, payload in forged(keys, tick):
            attacker.put(key, payload)

    keys, trace = run_under_attack(tmp_path, "hostile", put_forged)
    analysis = subprocess.run([*SWARM, "analyze", str(trace), "--json"], capture_output=True,
                              text=True, timeout=60)  # fmt: skip
    assert analysis.returncode == 0, analysis.stderr
    rejected = json.loads(analysis.stdout)["rejected"]
    by_key = rejected["by_key"]
    # every receiver of each forged message refused it, under its reason
    assert by_key[keys.end()] == {"inconsistent": 4 + 1 + 1}  # agents, coordinator, recorder
    assert by_key[keys.state()] == {"future": 4 + 1 + 1}  # agents, coordinator, recorder
    assert by_key[keys.command(0)] == {"future": 1 + 1}  # world, recorder
    assert by_key[keys.command(1)] == {"out_of_range": 1 + 1}
    assert by_key[keys.rk()] == {"sender": 4 + 1 + 1}  # agents, world, recorder
    assert rejected["total"] == 6 + 6 + 2 + 2 + 6


@pytest.mark.parametrize("size", [1 << 20, 10 << 20], ids=["1MB", "10MB"])
def test_large_puts_never_wedge_a_lockstep_run(tmp_path: Path, size: int) -> None:
    blob = bytes(size)

    def put_large(attacker: zenoh.Session, keys: Keys, tick: int) -> None:
        for key in (keys.state(), keys.command(0), keys.state(), keys.command(0)):
            # BLOCK: a put's default, DROP, lets a busy transport drop all four on the way,
            # and then nothing is tested (seen under load: nothing was rejected)
            attacker.put(key, blob, congestion_control=zenoh.CongestionControl.BLOCK)

    keys, trace = run_under_attack(tmp_path, "large", put_large)
    rejected = read_run(trace).rejected
    # Every receiver dropped, undecoded, what reached it; nothing else was rejected.
    assert rejected and all(set(reasons) == {"oversize"} for reasons in rejected.values())
    expected = {"world": {keys.command(0)}, "recorder": {keys.command(0), keys.state()}}
    for node, reasons in rejected.items():
        assert set(reasons["oversize"]) <= expected.get(node, {keys.state()})
        assert all(1 <= n <= 2 for n in reasons["oversize"].values())
