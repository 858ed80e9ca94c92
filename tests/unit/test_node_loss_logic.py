"""Node loss without Zenoh (issue 14): the world, coordinator and agents as plain objects,
messages through the codec and routed by each node's WIRING, a node lost or back as the
Presence events the runtime would deliver (docs/reliability.md, docs/protocol.md)."""

from __future__ import annotations

import itertools
import time
from collections import Counter, deque

import numpy as np
import pytest

from agent.node import RK_HOLD_S, Agent
from coordinator.node import Coordinator
from swarm.config.run import RunConfig
from swarm.config.scenario import load_scenario
from swarm.equations.adaptation import balance_gain, interaction_range
from swarm.equations.dynamics import BRAKE_RATE_PER_S
from swarm.transport.events import Inbound, Presence
from swarm.transport.loop import Logic, Rejected
from swarm.transport.wiring import subscribes
from swarm.wire.control import NO_FREE_SLOT
from swarm.wire.keys import Keys
from swarm.wire.members import COORDINATOR, agent_name
from swarm.wire.messages import Command, Fault, Message, Rk, State, decode, encode, to_wire
from world.node import World

# r_beta = 250 m: robots 0-2 sense an obstacle from tick 0, so r_k flows every tick and a
# robot lost in the middle of a tick may be one the coordinator waits for.
OVERRIDES = ["controller.r_beta=250.0"]


class Bus:
    """Delivers every message, through msgpack, to the nodes whose wiring subscribes to its
    key, in send order (as one router does); keeps everything that was sent."""

    def __init__(self, duration: float) -> None:
        loaded = load_scenario("paper-fig5", OVERRIDES, duration=duration)
        self.config = RunConfig(loaded, "lockstep", 1.0, 100.0, 100.0, 10.0, False)
        self.keys = Keys("loss")
        self.said: list[str] = []  # what the world tells the launcher
        self.world = World(self.keys, self.config, Counter(), say=self.said.append)
        self.coordinator: Coordinator | None = Coordinator(self.keys, self.config, Counter())
        self.n = loaded.scenario.n_robots
        self.agents: dict[int, Agent] = {
            i: Agent(i, self.keys, self.config, Counter()) for i in range(self.n)
        }
        self.world.slots.claimed.update(range(self.n))
        self.world.slots.alive.update([COORDINATOR, *map(agent_name, range(self.n))])
        self.pending: deque[tuple[str, Message]] = deque(self.world.start(time.monotonic()))
        self.sent: list[tuple[str, Message]] = []
        self.rejected: list[str] = []

    def _nodes(self) -> list[tuple[Logic, int | None]]:
        out: list[tuple[Logic, int | None]] = [(self.world, None)]
        if self.coordinator is not None:
            out.append((self.coordinator, None))
        out.extend((agent, i) for i, agent in self.agents.items())
        return out

    def _deliver(self, key: str, message: Message) -> None:
        payload = encode(message)
        kind = self.keys.kind_of(key)
        assert kind is not None
        event = Inbound(key, decode(kind, payload), payload, time.time_ns())
        for node, robot in self._nodes():
            wiring = node.wiring
            assert wiring is not None
            if not subscribes(wiring, self.keys, self.config, robot, key):
                continue
            try:
                self.pending.extend(node.handlers()[kind](event))
            except Rejected as exc:
                self.rejected.append(f"{wiring.member}: {exc}")

    def run_until(self, tick: int) -> None:
        """Until the world has published the state of ``tick`` (or the run is over)."""
        while self.pending and self.world.model.tick < tick:
            key, message = self.pending.popleft()
            self.sent.append((key, message))
            self._deliver(key, message)

    def presence(self, member: str, alive: bool) -> None:
        for node, _ in self._nodes():
            self.pending.extend(node.on_presence(Presence(member, alive)))

    def kill_agent(self, robot: int) -> None:
        del self.agents[robot]
        self.presence(agent_name(robot), False)

    def restart_agent(self) -> int:
        answer = self.world.slots.claim(None, True, "restarted")
        assert isinstance(answer, dict), answer
        robot = int(answer["robot"])
        self.agents[robot] = Agent(robot, self.keys, self.config, Counter(), joining=True)
        self.presence(agent_name(robot), True)
        return robot

    def kill_coordinator(self) -> None:
        self.coordinator = None
        self.presence(COORDINATOR, False)

    def restart_coordinator(self) -> None:
        self.coordinator = Coordinator(self.keys, self.config, Counter(), joining=True)
        self.presence(COORDINATOR, True)

    def of(self, kind: type[Message]) -> list:
        return [m for _, m in self.sent if isinstance(m, kind)]

    def faults(self) -> list[tuple[str, str, str, int]]:
        return [(f.header.sender, f.node, f.event, f.header.tick) for f in self.of(Fault)]


def test_a_fault_free_state_is_on_the_wire_as_before() -> None:
    """The optional fields stay off the wire at their defaults: bit-identical traces."""
    bus = Bus(0.1)
    bus.run_until(5)
    for state in bus.of(State):
        assert "lost" not in to_wire(state) and "coordinator" not in to_wire(state)
    lost = State(state.header, state.p, state.v, state.target_p, state.target_v,
                 state.sensed, np.array([1]), False)  # fmt: skip
    again = decode("state", encode(lost))
    assert isinstance(again, State) and again.lost.tolist() == [1] and again.coordinator is False


def test_a_slot_is_free_after_the_start_only_once_its_agent_is_lost() -> None:
    bus = Bus(1.0)
    bus.run_until(3)
    assert bus.world.slots.claim(None, True, "late") == NO_FREE_SLOT
    taken = "robot id {} is already claimed by another agent"
    assert bus.world.slots.claim(2, True, "late") == taken.format(2)
    bus.kill_agent(2)
    assert bus.said == ["agent/2 left the run at tick 3; the world brakes it"]
    assert bus.world.slots.claim(1, True, "late") == taken.format(1)
    assert bus.world.slots.claim(None, True, "late") == {"robot": 2}


def test_a_lost_agent_is_braked_kept_in_the_state_and_rejoins_from_the_next_state() -> None:
    bus = Bus(2.0)
    dt = bus.config.scenario.sim.dt
    bus.run_until(50)  # the state of tick 50 is out, nobody has received it yet
    bus.kill_agent(1)  # robot 1 senses: the coordinator must not wait for its repulsion
    bus.run_until(100)
    states = {s.header.tick: s for s in bus.of(State)}
    assert ("world", "agent/1", "lost", 50) in bus.faults()
    assert all(states[k].lost.tolist() == [1] for k in range(51, 100))
    assert all(1 not in states[k].sensed.tolist() for k in range(51, 100))
    assert 1 not in {c.robot for c in bus.of(Command) if c.header.tick >= 50}
    # eq. 1 under u = -c m v (zero-order hold): v_{k+1} = (1 - c dt) v_k, exactly
    v = [states[k].v[1] for k in range(50, 100)]
    for before, after in itertools.pairwise(v):
        assert np.allclose(after, before * (1 - BRAKE_RATE_PER_S * dt), rtol=1e-12, atol=0)
    assert np.linalg.norm(v[-1]) < np.linalg.norm(v[0]) * 0.62  # e^{-0.5}: braked
    # the others keep it in the shared state, as a neighbour
    assert all(states[k].p.shape[0] == bus.n for k in states)

    robot = bus.restart_agent()
    assert robot == 1
    bus.run_until(bus.config.scenario.n_ticks)
    assert bus.world.ended is not None and bus.world.ended.ok, bus.world.ended
    states = {s.header.tick: s for s in bus.of(State)}
    back = min(k for k in states if k > 100 and not states[k].lost.size)
    assert ("world", "agent/1", "rejoined", back) in bus.faults()
    commands = sorted(c.header.tick for c in bus.of(Command) if c.robot == 1)
    assert commands[-1] == bus.config.scenario.n_ticks - 1  # control resumed to the end
    assert [k for k in commands if k >= 50] == list(range(back, bus.config.scenario.n_ticks))
    assert not bus.rejected, bus.rejected[:5]


def test_every_agent_lost_ends_the_run_naming_the_last() -> None:
    bus = Bus(1.0)
    bus.run_until(10)
    for i in range(bus.n):
        bus.kill_agent(i)
    bus.run_until(20)
    end = bus.world.ended
    assert end is not None and not end.ok
    assert "every agent left the run" in end.reason and "left the run at tick 10" in end.reason


def test_a_lost_coordinator_is_held_then_falls_back_and_a_restarted_one_resumes() -> None:
    bus = Bus(6.0)
    dt = bus.config.scenario.sim.dt
    bus.run_until(50)
    last = bus.of(Rk)[-1]
    bus.kill_coordinator()
    hold_ticks = round(RK_HOLD_S / dt)
    bus.run_until(50 + hold_ticks + 50)
    faults = bus.faults()
    assert ("world", COORDINATOR, "lost", 50) in faults
    agents = [agent_name(i) for i in range(bus.n)]
    held = {sender: tick for sender, _, event, tick in faults if event == "held"}
    fallback = {sender: tick for sender, _, event, tick in faults if event == "fallback"}
    assert set(held) == set(fallback) == set(agents)
    assert set(held.values()) == {50}  # every agent stopped waiting in the tick of the loss
    assert set(fallback.values()) == {50 + hold_ticks}  # RK_HOLD_S of sim time later
    assert last.header.tick < 50 and not [r for r in bus.of(Rk) if r.header.tick >= 50]
    states = {s.header.tick: s for s in bus.of(State)}
    assert all(not states[k].coordinator for k in range(51, 50 + hold_ticks + 50))

    bus.restart_coordinator()
    bus.run_until(bus.config.scenario.n_ticks)
    assert bus.world.ended is not None and bus.world.ended.ok, bus.world.ended
    states = {s.header.tick: s for s in bus.of(State)}
    back = min(k for k in states if k > 50 and states[k].coordinator)
    assert ("world", COORDINATOR, "rejoined", back) in bus.faults()
    rks = sorted(r.header.tick for r in bus.of(Rk) if r.header.tick >= 50)
    assert rks[0] == back  # the restarted coordinator took up at the world's tick
    resumed = {sender: tick for sender, _, event, tick in bus.faults() if event == "resumed"}
    assert set(resumed) == set(agents) and set(resumed.values()) == {back}
    assert not bus.rejected, bus.rejected[:5]


@pytest.mark.parametrize("lost_before_repulsion", [True, False])
def test_the_coordinator_does_not_wait_for_a_robot_lost_in_its_tick(
    lost_before_repulsion: bool,
) -> None:
    bus = Bus(1.0)
    bus.run_until(20)
    if not lost_before_repulsion:  # its repulsion is in: r_k counts it, as sent
        while not any(k.endswith("agent/0/repulsion") for k, _ in bus.sent[-8:]):
            key, message = bus.pending.popleft()
            bus.sent.append((key, message))
            bus._deliver(key, message)
    bus.kill_agent(0)
    bus.run_until(60)
    assert bus.world.model.tick == 60
    assert not bus.rejected, bus.rejected[:5]


def test_the_coordinator_takes_states_only_in_order_and_not_past_an_awaited_r_k() -> None:
    """The state it now reads must not let a forged one move it: any tick but the next is
    refused, and so is the next while the r_k the agents wait for is not out."""
    bus = Bus(1.0)
    bus.run_until(20)  # the state of tick 20 is out; robots 0-2 sense: r_k is awaited
    key, state = next((k, m) for k, m in bus.pending if isinstance(m, State))
    coordinator = bus.coordinator
    assert coordinator is not None
    coordinator.on_state(state)  # tick 20, before its repulsions: taken
    header = state.header
    for tick, reason in ((19, "stale"), (20, "duplicate"), (21, "future"), (25, "future")):
        forged = State(type(header)(tick, header.t, header.sender, header.stamp_ns), state.p,
                       state.v, state.target_p, state.target_v, state.sensed)  # fmt: skip
        with pytest.raises(Rejected) as info:
            coordinator.on_state(forged)
        assert info.value.reason == reason, (tick, info.value)
    assert key.endswith("world/state")


def test_an_agent_refuses_a_state_ahead_even_one_that_says_it_is_lost() -> None:
    bus = Bus(1.0)
    bus.run_until(20)
    _, state = next((k, m) for k, m in bus.pending if isinstance(m, State))
    agent = bus.agents[3]
    header = state.header
    ahead = type(header)(header.tick + 5, header.t, header.sender, header.stamp_ns)
    for lost in (np.zeros(0, dtype=np.int64), np.array([3])):
        forged = State(ahead, state.p, state.v, state.target_p, state.target_v, state.sensed,
                       lost)  # fmt: skip
        with pytest.raises(Rejected) as info:
            agent.on_state(forged)
        assert info.value.reason == "future"
        assert agent.started and not agent.joining
    bus.run_until(40)
    assert bus.world.model.tick == 40 and not bus.rejected


def test_realtime_the_world_brakes_a_lost_robot_and_an_agent_falls_back_on_a_stale_r_k() -> None:
    loaded = load_scenario("paper-fig5", OVERRIDES, duration=1.0)
    config = RunConfig(loaded, "realtime", 1.0, 100.0, 100.0, 10.0, False)
    keys = Keys("loss-rt")
    world = World(keys, config, Counter())
    world.slots.claimed.update(range(4))
    world.start(time.monotonic())
    world.u[:] = 1.0  # every robot's held command
    out = world.on_presence(Presence(agent_name(2), False))
    assert [m.event for _, m in out if isinstance(m, Fault)] == ["lost"]
    v = world.model.v[2].copy()
    states = [m for _, m in world.on_timer(time.monotonic()) if isinstance(m, State)]
    dt = config.scenario.sim.dt
    assert np.array_equal(world.model.v[2], v * (1 - BRAKE_RATE_PER_S * dt))  # not u = 1
    assert states[0].lost.tolist() == [2]
    world.on_presence(Presence(agent_name(2), True))
    states = [m for _, m in world.on_timer(time.monotonic()) if isinstance(m, State)]
    assert not states[0].lost.size and not world.u[2].any()  # back, from a zero command

    agent = Agent(3, keys, config, Counter())  # robot 3 senses nothing: no sensing to wait for
    state = states[0]
    agent.on_state(state)
    r_k = agent.unsensed.r_k * 0.9
    rk = Rk(type(state.header)(state.header.tick, state.header.t, COORDINATOR, 1), r_k,
            interaction_range(r_k, agent.ctrl), balance_gain(r_k, agent.ctrl))  # fmt: skip
    agent.on_rk(rk)
    now = time.monotonic()
    fresh = agent.on_timer(now)
    assert [m.kind for _, m in fresh] == ["repulsion", "command"]  # on the r_k it has
    events = [m.event for _, m in agent.on_timer(now + RK_HOLD_S + 0.1) if isinstance(m, Fault)]
    assert events == ["held", "fallback"]  # older than RK_HOLD_S wall seconds: r_0^alpha
    later = agent.on_rk(Rk(type(rk.header)(rk.header.tick + 1, rk.header.t, COORDINATOR, 2),
                           rk.r_k, rk.r_alpha, rk.k_d))  # fmt: skip
    assert not later  # resumed at its next command, on the fresh r_k
    resumed = agent.on_timer(time.monotonic())
    assert [m.event for _, m in resumed if isinstance(m, Fault)] == ["resumed"]


def test_realtime_an_agent_holds_on_the_worlds_word_and_resumes_once() -> None:
    """The world sees a coordinator's loss first (a client's departure check takes 0.5 s,
    and the state saying so resets the agent's own notice): its state alone starts the hold.
    A restarted coordinator's first r_k comes before the world readmits it: no second hold
    on the next state, one ``resumed`` once the world counts on it again."""
    loaded = load_scenario("paper-fig5", OVERRIDES, duration=1.0)
    config = RunConfig(loaded, "realtime", 1.0, 100.0, 100.0, 10.0, False)
    keys = Keys("loss-rt2")
    world = World(keys, config, Counter())
    world.slots.claimed.update(range(4))
    world.start(time.monotonic())

    def state() -> State:
        return next(m for _, m in world.on_timer(time.monotonic()) if isinstance(m, State))

    agent = Agent(3, keys, config, Counter())
    first = state()
    agent.on_state(first)
    r_k = agent.unsensed.r_k * 0.9
    rk = Rk(type(first.header)(first.header.tick, first.header.t, COORDINATOR, 1), r_k,
            interaction_range(r_k, agent.ctrl), balance_gain(r_k, agent.ctrl))  # fmt: skip
    agent.on_rk(rk)
    assert not [m for _, m in agent.on_timer(time.monotonic()) if isinstance(m, Fault)]

    def faults() -> list[tuple[str, int]]:
        out = agent.on_timer(time.monotonic())
        return [(m.event, m.header.tick) for _, m in out if isinstance(m, Fault)]

    world.on_presence(Presence(COORDINATOR, False))
    without = state()
    assert not without.coordinator
    agent.on_state(without)
    assert faults() == [("held", without.header.tick)]  # at the state's tick, not 0
    agent.on_presence(Presence(COORDINATOR, False))  # its own notice, 0.5 s later
    assert faults() == []
    agent.on_rk(Rk(type(rk.header)(without.header.tick, without.header.t, COORDINATOR, 2),
                   rk.r_k, rk.r_alpha, rk.k_d))  # fmt: skip  # the restarted one's first
    agent.on_presence(Presence(COORDINATOR, True))
    agent.on_state(state())  # the world has not readmitted it yet
    assert faults() == []
    world.on_presence(Presence(COORDINATOR, True))
    back = state()
    assert back.coordinator
    agent.on_state(back)
    assert faults() == [("resumed", back.header.tick)]
    assert faults() == []


def test_realtime_the_hold_counts_from_the_last_r_k_however_the_loss_was_learnt() -> None:
    """Its own notice first (not the world's state): the fallback still comes RK_HOLD_S
    after the last r_k, as for an agent that learnt it from the state, so they agree."""
    loaded = load_scenario("paper-fig5", OVERRIDES, duration=1.0)
    config = RunConfig(loaded, "realtime", 1.0, 100.0, 100.0, 10.0, False)
    keys = Keys("loss-rt3")
    world = World(keys, config, Counter())
    world.slots.claimed.update(range(4))
    world.start(time.monotonic())
    state = next(m for _, m in world.on_timer(time.monotonic()) if isinstance(m, State))
    agent = Agent(3, keys, config, Counter())
    agent.on_state(state)
    r_k = agent.unsensed.r_k * 0.9
    rk = Rk(type(state.header)(state.header.tick, state.header.t, COORDINATOR, 1), r_k,
            interaction_range(r_k, agent.ctrl), balance_gain(r_k, agent.ctrl))  # fmt: skip
    agent.on_rk(rk)
    last_rk = time.monotonic()
    agent.on_presence(Presence(COORDINATOR, False))

    def events(at: float) -> list[str]:
        return [m.event for _, m in agent.on_timer(at) if isinstance(m, Fault)]

    assert events(last_rk + 1.0) == ["held"]
    assert events(last_rk + RK_HOLD_S + 0.1) == ["fallback"]
