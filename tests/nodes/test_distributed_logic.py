"""Node logic without Zenoh, and the runtime's rejection of bad messages with real Zenoh."""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator

import msgpack
import numpy as np
import pytest
import zenoh

from agent.node import Agent
from coordinator.node import Coordinator
from swarm.config.run import RunConfig
from swarm.config.scenario import LoadedScenario, load_scenario, with_network_flags
from swarm.equations.adaptation import adapt
from swarm.sim.reference import TickRecord, simulate
from swarm.transport.endpoints import Endpoints as Net
from swarm.transport.events import Inbound, Presence
from swarm.transport.loop import Logic, NodeFailure, Rejected, drive
from swarm.transport.runtime import Counters, Runtime
from swarm.wire.keys import Keys
from swarm.wire.messages import (
    MAX_KEY_CHARS,
    MAX_REJECTED_KEYS,
    OTHER_KEY,
    SCHEMA_VERSION,
    Command,
    End,
    Header,
    Out,
    Reason,
    Repulsion,
    Tally,
    decode,
    encode,
)
from tests.processes import free_port
from world.messages import sensing_robots
from world.node import RECORDER_GRACE_S, World


def _through_codec(key: str, message, keys: Keys) -> Inbound:
    payload = encode(message)
    return Inbound(key, decode(keys.kind_of(key), payload), payload, time.time_ns())


def _decoded(key: str, message, keys: Keys):
    """What a typed handler receives: the message after the wire's codec."""
    return _through_codec(key, message, keys).message


def _lockstep_ticks(loaded: LoadedScenario) -> Iterator[tuple[TickRecord, list[object]]]:
    """The world, coordinator and agents driven by hand, messages through msgpack, beside the
    reference: per tick, its record and the messages of that tick the nodes sent."""
    config = RunConfig(loaded, "lockstep", 1.0, 100.0, 100.0, 10.0, False)
    keys = Keys("logic")
    world = World(keys, config, Counter())
    coordinator = Coordinator(keys, config, Counter())
    n = loaded.scenario.n_robots
    agents = [Agent(i, keys, config, Counter()) for i in range(n)]
    # Who takes which kind, as the nodes declare it (docs/protocol.md); robot i's sensing
    # goes to agent i only.
    receivers: dict[str, list[Callable[[Inbound], list[Out]]]] = {}
    for node in (world, coordinator, *agents):
        for kind, handler in node.handlers().items():
            if kind in ("state", "repulsion", "rk", "command"):
                receivers.setdefault(kind, []).append(handler)
    pending = world.start(time.monotonic())
    for record in simulate(loaded.scenario):
        sent: list[tuple[str, object]] = []
        while pending:  # deliver in send order until the world has published tick k + 1
            key, msg = pending.pop(0)
            sent.append((key, msg))
            kind = keys.kind_of(key)
            handlers = receivers.get(kind, [])
            if kind == "sensing":
                handlers = [agents[msg.robot].handlers()["sensing"]]
            for handler in handlers:
                pending += handler(_through_codec(key, msg, keys))
            if kind == "state" and msg.header.tick == record.obs.tick + 1:
                break
        yield record, [m for _, m in sent if m.header.tick == record.obs.tick]
    assert world.ended is not None and world.ended.ok and world.model.tick == record.obs.tick + 1


def _commands(messages: list[object]) -> np.ndarray:
    return np.array([m.u for m in sorted((m for m in messages if m.kind == "command"),
                                         key=lambda m: m.robot)])  # fmt: skip


@pytest.mark.parametrize(
    "overrides",
    [
        [],  # nothing sensed in the first second: no sensing, repulsion or rk message at all
        ["controller.r_beta=250.0"],  # robots 0-2 sense, robot 3 does not
        ["controller.r_beta=213.6"],  # nobody senses until robot 2 does, from tick 78
    ],
)
def test_node_logic_equals_the_reference_bit_for_bit(overrides: list[str]) -> None:
    loaded = load_scenario("paper-fig5", overrides, duration=1.0)
    for record, this_tick in _lockstep_ticks(loaded):
        kinds = Counter(m.kind for m in this_tick)
        sensing = sensing_robots(record.obs).size
        assert kinds["sensing"] == kinds["repulsion"] == sensing
        assert kinds["rk"] == (1 if sensing else 0)
        for msg in this_tick:
            if msg.kind == "rk":
                assert (msg.r_k, msg.r_alpha, msg.k_d) == (
                    record.adaptation.r_k, record.adaptation.r_alpha, record.adaptation.k_d,
                )  # fmt: skip
        assert np.array_equal(_commands(this_tick), record.u)


# Robot 0 senses an obstacle at 221.4 m from tick 0, stops as the formation forms (tick ~20),
# starts again (~79) and stops again (~132); robot 2 senses throughout.
SENSING_STOPS = ["controller.r_beta=221.45"]


@pytest.mark.parametrize(
    "latency",
    [
        ["state=3ticks"],
        ["state=loss=50%"],  # seed 7 loses robot 0's state of tick 20, when it stops sensing
        ["state=3ticks+-2ticks,loss=10%", "rk=2ticks", "command=1ticks"],
        ["repulsion=2ticks,loss=20%"],
    ],
    ids=["state-delay", "state-loss", "jitter-loss-all", "repulsion-only"],
)
def test_node_logic_with_a_channel_model_equals_the_reference_while_sensing_stops(
    latency: list[str],
) -> None:
    # Issue 13: under a state delay a robot's repulsion is eq. 9 on the sensing it holds, so
    # for a few ticks after it stops sensing its repulsion is not (0, 0) although tick k's
    # `sensed` no longer lists it. The coordinator took that list to mean (0, 0) and so
    # dropped r_k d ticks before the reference did.
    loaded = with_network_flags(load_scenario("paper-fig5", SENSING_STOPS, duration=1.5),
                                latency, seed=7)  # fmt: skip
    n = loaded.scenario.n_robots
    lagging = 0  # ticks in which a robot's held sensing lists an obstacle that tick k's does not
    senders: set[int] = set()  # how many repulsions a tick has
    for record, this_tick in _lockstep_ticks(loaded):
        unlisted = np.ones(n, dtype=bool)
        unlisted[sensing_robots(record.obs)] = False
        lagging += int(np.any(unlisted & (record.repulsion.count > 0)))
        [rk] = [m for m in this_tick if m.kind == "rk"]
        assert (rk.r_k, rk.r_alpha, rk.k_d) == (
            record.adaptation.r_k, record.adaptation.r_alpha, record.adaptation.k_d,
        ), record.obs.tick  # fmt: skip
        assert np.array_equal(_commands(this_tick), record.u), record.obs.tick
        senders.add(sum(m.kind == "repulsion" for m in this_tick))
    assert lagging > 0 or not latency[0].startswith("state")  # the case the issue is about
    assert senders == {n}  # every robot's link carries its repulsion, every tick


def test_the_coordinator_waits_for_as_many_repulsions_as_they_say_sense() -> None:
    loaded = load_scenario("paper-fig5", duration=1.0)
    config = RunConfig(loaded, "lockstep", 1.0, 100.0, 100.0, 10.0, False)
    keys = Keys("logic")
    coordinator = Coordinator(keys, config, Counter())

    def repulsion(robot: int, sensing: int) -> Repulsion:
        header = Header(0, 0.0, f"agent/{robot}", 1)
        return _decoded(keys.repulsion(robot), Repulsion(header, robot, 2.5, 1.0, sensing),
                              keys)  # fmt: skip

    with pytest.raises(Rejected, match="says 0 robots sense"):
        coordinator.on_repulsion(repulsion(0, 0))
    assert coordinator.on_repulsion(repulsion(0, 2)) == []  # one of two
    with pytest.raises(Rejected, match="disagree"):
        coordinator.on_repulsion(repulsion(1, 3))
    [(key, rk)] = coordinator.on_repulsion(repulsion(2, 2))
    sums = np.array([2.5, 0.0, 2.5, 0.0])
    expected = adapt(sums, np.array([1.0, 0.0, 1.0, 0.0]), loaded.scenario.controller)
    assert key == keys.rk() and rk.header.tick == 0 and rk.r_k == expected.r_k
    with pytest.raises(Rejected, match="tick 0 while gathering tick 1"):
        coordinator.on_repulsion(repulsion(3, 2))
    # nobody sensed in ticks 1-4, so nothing came for them: tick 5 is the next one gathered
    header = Header(5, 0.05, "agent/3", 1)
    late = Repulsion(header, 3, 2.5, 1.0, 1)
    [(_, rk)] = coordinator.on_repulsion(_decoded(keys.repulsion(3), late, keys))
    assert rk.header.tick == 5


def test_a_coordinator_that_hears_nothing_while_nobody_senses_keeps_waiting() -> None:
    # paper-fig5 has minutes without a sensed obstacle, hence without a repulsion; only the
    # world, which waits for commands, can tell a stuck run from a quiet one.
    loaded = load_scenario("paper-fig5", duration=1.0)
    quiet = Coordinator(Keys("logic"), RunConfig(loaded, "lockstep", 1.0, 100.0, 100.0, 10.0,
                                                 False), Counter())  # fmt: skip
    quiet.started = True
    assert quiet.stalled(3600.0) is None
    # With a channel model r_k goes every tick, so silence there is a missing peer.
    modelled = with_network_flags(loaded, ["rk=20ms"])
    config = RunConfig(modelled, "lockstep", 1.0, 100.0, 100.0, 10.0, False)
    waiting = Coordinator(Keys("logic"), config, Counter())
    waiting.started = True
    assert waiting.stalled(5.0) is None
    assert "no repulsion" in (waiting.stalled(11.0) or "")


def test_bad_messages_are_counted_per_reason_and_never_raise() -> None:
    port = free_port()
    router = Runtime(Net("router", (), (f"tcp/127.0.0.1:{port}",)), Keys("bad"), "router")
    keys = Keys("bad")
    net = Net("client", (f"tcp/127.0.0.1:{port}",))
    node = Runtime(net, keys, "world")
    sender = zenoh.open(_client(port))
    try:
        node.subscribe(f"{keys.prefix}/agent/*/command")
        node.announce()  # as in the protocol: a visible token means the subscription is in place
        deadline = time.monotonic() + 10
        while not list(sender.liveliness().get(keys.alive("world"), timeout=1.0)):
            assert time.monotonic() < deadline, "the node's token never appeared"
        u = np.array([0.0, 1.0]).tobytes()
        good = msgpack.packb({"ver": SCHEMA_VERSION, "tick": 0, "t": 0.0, "sender": "agent/1",
                              "stamp_ns": 1, "robot": 1, "u": u})  # fmt: skip
        impostor = msgpack.packb({"ver": SCHEMA_VERSION, "tick": 0, "t": 0.0, "sender": "agent/2",
                                  "stamp_ns": 1, "robot": 1, "u": u})  # fmt: skip
        for payload in (b"\xc1garbage", impostor, msgpack.packb({"ver": 9}), good):
            sender.put(keys.command(1), payload)
        event = node.next(10.0)
        assert isinstance(event, Inbound) and event.message.header.sender == "agent/1"
        rejected = node.counters.rejected
        assert sum(rejected.values()) == 3
        key = keys.command(1)
        assert rejected == {(Reason.NOT_MSGPACK, key): 1, (Reason.SENDER, key): 1,
                            (Reason.MALFORMED, key): 1}  # fmt: skip
    finally:
        sender.close()
        node.close()
        router.close()


class _WorldThatEndsOnACommand(Logic):
    """Handles one command on Zenoh's thread: ends the run on a key it hears itself, or fails."""

    def __init__(self, keys: Keys, fail: bool) -> None:
        super().__init__()
        self.keys, self.fail, self.heard_end = keys, fail, False

    def handlers(self):
        return {"command": self.on_command, "end": self.on_end}

    def on_command(self, event: Inbound):
        if self.fail:
            raise NodeFailure("the handler gave up")
        header = Header(event.message.header.tick, 0.0, "world", 1)
        return [(self.keys.end(), End(header, 1, "complete", True))]

    def on_end(self, event: Inbound):
        self.heard_end = self.finished = True
        return []

    def stalled(self, idle: float) -> str | None:
        return "nothing arrived" if idle > 20.0 else None


def _drive_on_one_command(fail: bool) -> tuple[_WorldThatEndsOnACommand, list[BaseException]]:
    """drive() a world node over a real router while one agent command arrives."""
    port = free_port()
    keys = Keys("inline")
    router = Runtime(Net("router", (), (f"tcp/127.0.0.1:{port}",)), keys, "router")
    node = Runtime(Net("client", (f"tcp/127.0.0.1:{port}",)), keys, "world")
    sender = zenoh.open(_client(port))
    logic = _WorldThatEndsOnACommand(keys, fail)
    raised: list[BaseException] = []

    def run() -> None:
        try:
            drive(node, logic)
        except BaseException as exc:  # what the node's main thread would see
            raised.append(exc)

    node.subscribe(f"{keys.prefix}/agent/*/command")
    node.subscribe(keys.end())
    node.announce()
    deadline = time.monotonic() + 10
    while not list(sender.liveliness().get(keys.alive("world"), timeout=1.0)):
        assert time.monotonic() < deadline, "the node's token never appeared"
    loop = threading.Thread(target=run, daemon=True)
    loop.start()
    while node._sink is None:  # drive() is in its loop: the command is handled on Zenoh's thread
        time.sleep(0.01)
    header = Header(0, 0.0, "agent/1", 1)
    sender.put(keys.command(1), encode(Command(header, 1, np.zeros(2))))
    loop.join(30.0)
    assert not loop.is_alive(), "drive() hung: the node's logic deadlocked"
    sender.close()
    node.close()
    router.close()
    return logic, raised


def test_a_message_a_node_sends_itself_from_a_handler_is_handled_not_deadlocked() -> None:
    # Zenoh delivers a node's own message inside its put, on the thread that holds the lock.
    logic, raised = _drive_on_one_command(fail=False)
    assert raised == [] and logic.heard_end


def test_a_handler_failure_on_zenohs_thread_stops_the_node_loop_with_its_reason() -> None:
    logic, raised = _drive_on_one_command(fail=True)
    assert [str(e) for e in raised] == ["the handler gave up"]
    assert isinstance(raised[0], NodeFailure) and not logic.heard_end


def _client(port: int) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return config


def test_a_repeated_slot_claim_gets_the_same_slot_back() -> None:
    # An agent whose claim answer came too late asks again with the same claimant id.
    from world.node import Slots

    slots = Slots(3)
    assert slots.claim(None, False, "zid-a") == {"robot": 0}
    assert slots.claim(None, False, "zid-a") == {"robot": 0}
    assert slots.claim(None, False, "zid-b") == {"robot": 1}
    assert slots.claim(1, False, "zid-b") == {"robot": 1}
    assert slots.claim(1, False, "zid-c") == "robot id 1 is already claimed by another agent"
    assert slots.claimed == {0, 1}


def test_the_recorder_tally_may_arrive_after_its_token_is_gone() -> None:
    """Its tally and its leaving travel separately; the world must not call the tally missing."""
    loaded = load_scenario("paper-fig5", duration=0.05)
    config = RunConfig(loaded, "lockstep", 1.0, 100.0, 100.0, 10.0, True)
    keys = Keys("race")
    world = World(keys, config, Counter())
    world.start(time.monotonic())
    world.end(True, "complete")
    world.on_presence(Presence("recorder", False))
    assert not world.finished  # the tally may still be on its way
    assert world.stalled(0.0) is None and not world.finished  # within the grace
    tally = Tally(Header(0, 0.0, "recorder", time.time_ns()), {})
    world.on_tally(_decoded(keys.tally("recorder"), tally, keys))
    assert world.finished and world.recorder_tally is not None


def test_a_recorder_that_leaves_without_its_tally_ends_the_world_after_the_grace() -> None:
    loaded = load_scenario("paper-fig5", duration=0.05)
    config = RunConfig(loaded, "lockstep", 1.0, 100.0, 100.0, 10.0, True)
    world = World(Keys("gone"), config, Counter())
    world.start(time.monotonic())
    world.end(True, "complete")
    world.on_presence(Presence("recorder", False))
    world._recorder_gone_at = time.monotonic() - RECORDER_GRACE_S - 0.1  # the grace is over
    assert world.stalled(0.0) is None
    assert world.finished and world.recorder_tally is None


def test_rejection_counts_are_bounded_whatever_keys_arrive() -> None:
    counters = Counters()
    for i in range(10_000):  # a key flood: every message on a key of its own
        counters.reject(Reason.UNKNOWN_KEY, f"swarm/bad/x{i}/" + "y" * 500)
    counters.reject(Reason.OVERSIZE, "swarm/bad/world/state")
    assert len(counters.rejected_keys) == MAX_REJECTED_KEYS
    assert all(len(key) <= MAX_KEY_CHARS for _, key in counters.rejected)
    assert counters.rejected[Reason.UNKNOWN_KEY, OTHER_KEY] == 10_000 - MAX_REJECTED_KEYS
    assert counters.rejected[Reason.OVERSIZE, OTHER_KEY] == 1  # past the cap: shared
    by_reason = counters.rejected_by_reason()
    assert sum(sum(per.values()) for per in by_reason.values()) == 10_001
