"""A lockstep run paced to --speed (a live view at the wall clock's pace): the world holds a
complete tick's state until its time, on a clock the test sets; simulate's wait likewise."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from swarm.cli.simulate import pace_wait
from swarm.config.run import RunConfig
from swarm.config.scenario import load_scenario
from swarm.wire.keys import Keys
from swarm.wire.members import COORDINATOR, agent_name
from swarm.wire.messages import Command, Header, State
from world.node import World


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _world(paced: bool, speed: float = 0.5) -> tuple[World, Clock]:
    loaded = load_scenario("paper-fig5", duration=1.0)
    config = RunConfig(loaded, "lockstep", speed, 100.0, 100.0, 10.0, False, paced=paced)
    clock = Clock()
    world = World(Keys("pace"), config, Counter(), monotonic=clock)
    world.slots.claimed.update(range(4))
    world.slots.alive.update([COORDINATOR, *map(agent_name, range(4))])
    world.start(clock.now)
    return world, clock


def _commands(world: World, tick: int) -> list:
    out: list = []
    for robot in range(4):
        header = Header(tick, tick * 0.01, agent_name(robot), 1)
        out = world.on_command(Command(header, robot, np.zeros(2)))
    return out


def _states(out: list) -> list[int]:
    return [m.header.tick for _, m in out if isinstance(m, State)]


def test_a_paced_world_holds_a_complete_tick_until_its_time() -> None:
    world, clock = _world(paced=True, speed=0.5)  # 0.01 s ticks at 0.5x: one per 0.02 s
    assert world.mode.deadline() is None  # nothing held before the first tick is complete
    assert _commands(world, 0) == []  # complete, but its time (100.02) has not come
    assert world.mode.deadline() == pytest.approx(100.02)
    assert world.model.tick == 1  # advanced already: only the publishing waits
    clock.now = 100.02
    assert _states(world.on_timer(clock.now)) == [1]
    assert world.mode.deadline() is None
    clock.now = 100.5  # behind the clock: the next tick goes out at once
    assert _states(_commands(world, 1)) == [2]


def test_an_unpaced_lockstep_world_publishes_at_once() -> None:
    world, _clock = _world(paced=False)
    assert _states(_commands(world, 0)) == [1]
    assert world.mode.deadline() is None


def test_the_run_configuration_carries_the_pacing_to_every_node() -> None:
    world, _clock = _world(paced=True)
    body = world.config.to_body()
    assert body["paced"] is True and RunConfig.from_body(body).paced
    del body["paced"]  # a world of before the field: not paced
    assert not RunConfig.from_body(body).paced


def test_simulate_waits_only_while_it_is_ahead_of_the_clock() -> None:
    assert pace_wait(10, 0.01, start=5.0, now=5.04) == pytest.approx(0.06)
    assert pace_wait(10, 0.01, start=5.0, now=5.1) == 0.0
    assert pace_wait(10, 0.01, start=5.0, now=7.0) == 0.0
