"""The channel model at a receiver (swarm/channel/receiver.py, swarm/channel/realtime.py):
one interface, its lockstep, direct and realtime implementations, and the nodes' realtime
modes on it, against the model's own decisions (swarm/channel/model.py)."""

from __future__ import annotations

import itertools
import time
from collections import Counter

import numpy as np
import pytest

from agent.node import WIRING as AGENT_WIRING
from agent.node import Agent
from coordinator.node import WIRING as COORDINATOR_WIRING
from swarm.channel.model import NO_MESSAGE, NetworkModel
from swarm.channel.realtime import (
    BATCH,
    NO_MEASUREMENT,
    Decision,
    Held,
    HeldMessages,
    NetLog,
    RealtimeLinks,
    RealtimeReceiver,
)
from swarm.channel.receiver import Arrival, Delivery, Direct, Latest, LinkName, LockstepReceiver
from swarm.config.run import RunConfig
from swarm.config.scenario import load_scenario, with_network_flags
from swarm.equations.adaptation import balance_gain, interaction_range
from swarm.transport.wiring import Input, Key, Wiring, channels_of
from swarm.wire.keys import Keys
from swarm.wire.messages import End, Header, Net, Repulsion, Rk, State, Tally
from world.node import World

LINK = LinkName("state", 2)


class FakeClock:
    """Wall nanoseconds that move only when told to."""

    def __init__(self) -> None:
        self.ns = 1_000_000_000

    def __call__(self) -> int:
        return self.ns


def test_direct_delivers_every_arrival_at_once() -> None:
    direct: Direct[str] = Direct()
    assert direct.arrive(Arrival(LINK, 7, "m", at=7)) == [Delivery(LINK, 7, "m")]
    assert direct.release(10**12) == [] and direct.next_due() is None


def test_lockstep_delivers_what_each_link_holds_as_its_own_inbox_would() -> None:
    model = NetworkModel.build({"rk": "2ticks+-1ticks,loss=30%"}, 3, 0.01, seed=9)
    receiver = LockstepReceiver(model, lambda link: f"r0-{link.robot}")
    inboxes = {robot: model.inbox("rk", robot, f"r0-{robot}") for robot in range(3)}
    seen_initial = seen_held = False
    for tick in range(120):
        for robot in range(3):
            link = LinkName("rk", robot)
            [delivery] = receiver.arrive(Arrival(link, tick, f"rk{tick}-{robot}", at=tick))
            held, value = inboxes[robot].receive(tick, f"rk{tick}-{robot}")
            assert delivery == Delivery(link, held, value)
            seen_initial |= held == NO_MESSAGE
            seen_held |= held not in (NO_MESSAGE, tick)
    assert seen_initial and seen_held  # the spec both delays and starts from the initial value
    assert receiver.release(10**9) == [] and receiver.next_due() is None


def test_latest_keeps_the_newest_by_send_tick() -> None:
    latest = Latest("initial")
    assert latest.send_tick == NO_MESSAGE
    assert latest.offer(Delivery(LINK, 4, "four"))
    assert not latest.offer(Delivery(LINK, 3, "three"))  # released late: older
    assert latest.offer(Delivery(LINK, 4, "four again"))  # the same tick, sent again
    assert (latest.message, latest.send_tick) == ("four again", 4)


def test_held_messages_leave_by_due_time_then_arrival_order() -> None:
    heap = HeldMessages()
    decision = Decision(LINK, 0, False, 5)
    for due, name in [(30, "c"), (10, "a"), (30, "d"), (20, "b")]:
        heap.hold(due, Held(Delivery(LINK, 0, name), decision, 0))
    assert heap.next_due() == 10 and heap.pop_due(9) is None
    out = []
    while (held := heap.pop_due(30)) is not None:
        out.append(held.delivery.message)
    assert out == ["a", "b", "c", "d"] and heap.next_due() is None
    heap.hold(5, Held(Delivery(LINK, 1, "x"), decision, 0))
    assert [h.delivery.message for h in heap.drain()] == ["x"] and len(heap) == 0


def test_the_net_log_reports_in_batches_with_the_newest_send_tick() -> None:
    log = NetLog(Keys("r"), "coordinator")
    for tick in range(BATCH + 10):
        log.record(Decision(LinkName("repulsion", tick % 4), tick, tick % 2 == 0, 3_000_000), 0.1)
    assert log.full()
    first, second = log.report(42)
    assert first[0] == Keys("r").net("coordinator")
    nets = [first[1], second[1]]
    assert all(isinstance(n, Net) for n in nets)
    assert [len(n.channels) for n in nets] == [BATCH, 10]  # type: ignore[union-attr]
    assert nets[1].header.tick == BATCH + 9 and nets[1].header.stamp_ns == 42
    assert nets[0].injected_s[:2] == [0.0, 0.003]  # type: ignore[union-attr]  # lost: none
    assert log.report(43) == [] and not log.full()


def _realtime(spec: dict[str, str], clock: FakeClock, speed: float = 2.0) -> RealtimeReceiver:
    model = NetworkModel.build(spec, 4, 0.01, seed=3)
    return RealtimeReceiver(model, speed, NetLog(Keys("r"), "agent/2"))


def test_realtime_decides_as_the_model_and_holds_for_the_delay_over_the_speed() -> None:
    clock = FakeClock()
    model = NetworkModel.build({"state": "30ms+-10ms,loss=20%"}, 4, 0.01, seed=3)
    receiver = RealtimeReceiver(model, 2.0, NetLog(Keys("r"), "agent/2"))
    link = model.link("state", [2])
    delivered = lost = 0
    for tick in range(200):
        expected = link.decide(tick)
        stamp = clock.ns - 1_000_000  # sent 1 ms before it came in
        arrival = Arrival(LINK, tick, f"s{tick}", at=clock.ns, stream="state", stamp_ns=stamp)
        assert receiver.arrive(arrival) == []  # lost, or held: never delivered on arrival
        if expected.lost[0]:
            lost += 1
            assert receiver.next_due() is None
            continue
        due = clock.ns + round(float(expected.delay_s[0]) / 2.0 * 1e9)
        assert receiver.next_due() == due
        assert receiver.release(due - 1) == []
        assert receiver.release(due) == [Delivery(LINK, tick, f"s{tick}")]
        delivered += 1
        clock.ns = due + 1
    assert delivered > 100 and lost > 10
    nets = receiver.log.report(0)
    rows = [row for _, net in nets for row in zip(*_columns(net), strict=True)]
    assert len(rows) == 200
    assert sum(row[3] for row in rows) == lost
    for row in rows:
        measured, injected = row[5], row[4]
        if row[3]:
            assert measured == NO_MEASUREMENT and injected == 0.0
        else:
            assert measured == pytest.approx(injected + 1e-3)  # the stamp was 1 ms earlier


def _columns(net: object) -> list[list[object]]:
    assert isinstance(net, Net)
    return [net.channels, net.robots, net.send_ticks, net.lost, net.injected_s, net.measured_s]


def test_realtime_numbers_the_messages_of_a_tick_per_stream() -> None:
    """State and sensing of one tick ride one link on two streams: the same decision; a
    second message on one stream in one tick is the next draw."""
    clock = FakeClock()
    spec = {"state": "5ticks+-5ticks"}
    receiver = _realtime(spec, clock, speed=1.0)
    link = NetworkModel.build(spec, 4, 0.01, seed=3).link("state", [2])
    for stream in ("state", "sensing", "state"):
        receiver.arrive(Arrival(LINK, 0, stream, at=0, stream=stream))
    assert len(receiver.release(10**15)) == 3
    [(_, net)] = receiver.log.report(0)
    delays = sorted(_columns(net)[4])
    first, second = link.decide(0, 0), link.decide(0, 1)
    assert first.delay_s[0] != second.delay_s[0]  # two draws: the case is not trivial
    expected = sorted(round(float(d.delay_s[0]) * 1e9) / 1e9 for d in (first, first, second))
    assert delays == expected


def test_realtime_passes_perfect_links_undecided_and_closes_before_the_tally() -> None:
    clock = FakeClock()
    receiver = _realtime({"rk": "10ms"}, clock)
    perfect = Arrival(LinkName("state", 1), 0, "s", at=clock.ns, stream="state")
    assert receiver.arrive(perfect) == [Delivery(perfect.link, 0, "s")]
    modelled = Arrival(LinkName("rk", 1), 0, "r", at=clock.ns, stream="rk")
    assert receiver.arrive(modelled) == []
    receiver.close()  # the tally is next: the held one is never delivered
    assert receiver.next_due() is None
    [(_, net)] = receiver.log.report(0)
    assert _columns(net)[5] == [NO_MEASUREMENT] and _columns(net)[3] == [0]
    # after the close nothing is decided any more
    assert receiver.arrive(modelled) == [Delivery(modelled.link, 0, "r")]


def test_the_links_a_node_models_follow_from_its_wiring() -> None:
    assert channels_of(AGENT_WIRING) == {"state": "state", "sensing": "state", "rk": "rk"}
    assert channels_of(COORDINATOR_WIRING) == {"repulsion": "repulsion"}
    model = NetworkModel.build({}, 4, 0.01)
    links = RealtimeLinks.of(model, 1.0, Keys("r"), "agent/2", channels_of(AGENT_WIRING), 2)
    header = Header(3, 0.03, "world", 1)
    zeros = np.zeros((4, 2))
    state = State(header, zeros, zeros, np.zeros(2), np.zeros(2), np.zeros(0, dtype=np.int64))
    assert links.link_of(state) == LinkName("state", 2)  # names no robot: the receiver's
    repulsion = Repulsion(header, 1, 0.0, 0.0, 1)
    coordinator = RealtimeLinks.of(
        model, 1.0, Keys("r"), "coordinator", channels_of(COORDINATOR_WIRING)
    )
    assert coordinator.link_of(repulsion) == LinkName("repulsion", 1)  # the message's robot
    assert links.link_of(End(header, 3, "complete", True)) is None
    bad = Wiring("x", (Input(Key("end"), End, "on_end", channel="nowhere"),), ())
    with pytest.raises(ValueError, match="nowhere"):
        channels_of(bad)


def _realtime_config(latency: list[str]) -> RunConfig:
    loaded = with_network_flags(load_scenario("paper-fig5", duration=1.0), latency, 5)
    return RunConfig(loaded, "realtime", 1.0, 100.0, 100.0, 10.0, False)


def test_a_realtime_agent_takes_a_state_when_its_link_delivers_it() -> None:
    config = _realtime_config(["state=40ms"])
    clock = FakeClock()
    keys = Keys("rt")
    world = World(keys, config, Counter())
    world.slots.claimed.update(range(4))
    [state] = [m for _, m in world.start(time.monotonic()) if isinstance(m, State)]
    agent = Agent(3, keys, config, Counter(), clock=clock)
    assert agent.on_state(state) == [] and agent.state is None  # held on its link
    due = agent.release_at()
    assert due is not None and agent.deadline() is None  # no timer before a state
    assert due == pytest.approx(time.monotonic() + 0.04, abs=0.02)
    clock.ns += 39_000_000
    assert agent.on_release(time.monotonic()) == [] and agent.state is None
    clock.ns += 1_000_000
    agent.on_release(time.monotonic())
    assert agent.state is state and agent.release_at() is None
    assert agent.deadline() is not None  # the timer runs from the first state
    # its tally counts the net report that goes out just before it
    *reports, (_, tally) = agent.on_end(End(Header(99, 1.0, "world", 1), 100, "complete", True))
    assert [m.kind for _, m in reports] == ["net"]
    assert isinstance(tally, Tally) and tally.counts == {keys.net("agent/3"): 1}


def test_a_realtime_agent_keeps_the_newest_r_k_its_link_delivers() -> None:
    """Jitter releases some r_k after a newer one: the agent never goes back to it."""
    spec = "20ms+-20ms"
    config = _realtime_config([f"rk={spec}"])
    clock = FakeClock()
    agent = Agent(0, Keys("rt"), config, Counter(), clock=clock)
    link = NetworkModel.build({"rk": spec}, 4, 0.01, seed=5).link("rk", [0])
    delays = [round(float(link.decide(tick).delay_s[0]) * 1e9) for tick in range(40)]
    due = [tick * 10_000_000 + delay for tick, delay in enumerate(delays)]
    assert any(a > b for a, b in itertools.pairwise(due))  # it does reorder
    held_ticks = []
    start = clock.ns
    for tick in range(40):
        clock.ns = start + tick * 10_000_000
        r_k = agent.unsensed.r_k * (0.5 + tick / 100)
        header = Header(tick, tick * 0.01, "coordinator", clock.ns)
        ctrl = agent.ctrl
        agent.on_rk(Rk(header, r_k, interaction_range(r_k, ctrl), balance_gain(r_k, ctrl)))
        agent.on_release(time.monotonic())
        held_ticks.append(-1 if agent.rk is None else agent.rk.header.tick)
    clock.ns += 10**9
    agent.on_release(time.monotonic())
    assert agent.rk is not None and agent.rk.header.tick == 39  # the newest wins at the end
    assert held_ticks == sorted(held_ticks) and held_ticks[-1] < 39
