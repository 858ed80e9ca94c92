"""The parts of one run's trace (a recorder restarted during the run): the recorder that
joins under way, the reader's join, and the world that goes on without its recorder."""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swarm.config.errors import UserError
from swarm.config.run import RunConfig
from swarm.config.scenario import LoadedScenario, load_scenario
from swarm.sim.reference import simulate
from swarm.sim.tracing import tick_messages
from swarm.trace.reader import read_run
from swarm.trace.recorder import JOIN_SETTLE_S, Recorder
from swarm.trace.writer import PART_METADATA_NAME, TraceWriter
from swarm.transport.events import Inbound, Presence
from swarm.transport.loop import Rejected
from swarm.wire.keys import Keys
from swarm.wire.members import COORDINATOR, RECORDER, WORLD, agent_name
from swarm.wire.messages import End, Header, Tally, decode, encode
from world.node import World

TICKS = 60  # paper-fig5's first 0.6 s


@pytest.fixture(scope="module")
def run() -> tuple[LoadedScenario, list[Any]]:
    loaded = load_scenario("paper-fig5", ["controller.r_beta=1000.0"], duration=TICKS / 100)
    records = list(simulate(loaded.scenario))
    assert len(records) == TICKS
    return loaded, records


def messages(keys: Keys, records: list[Any], ticks: range) -> list[tuple[str, Any]]:
    return [pair for r in records if r.obs.tick in ticks
            for pair in tick_messages(keys, r, 1_000, omit_rk=True)]  # fmt: skip


def write_part(path: Path, run_id: str, run: tuple[LoadedScenario, list[Any]], ticks: range,
               part: int = 1) -> None:  # fmt: skip
    loaded, records = run
    keys = Keys(run_id)
    with TraceWriter(path, keys, loaded, producer="test") as writer:
        if part > 1:
            joined = {"run_id": run_id, "part": str(part), "first_tick": str(ticks.start),
                      "continuation": "true"}  # fmt: skip
            writer.add_metadata(PART_METADATA_NAME, joined)
        for key, message in messages(keys, records, ticks):
            writer.write(key, message)


def test_two_parts_join_in_tick_order_with_the_gap_named(tmp_path: Path, run) -> None:
    one, two = tmp_path / "run.mcap", tmp_path / "run.part2.mcap"
    write_part(one, "r", run, range(0, 20))
    write_part(two, "r", run, range(35, TICKS), part=2)
    joined = read_run(two, one)  # given in any order: joined by tick
    _, records = run
    kept = [r for r in records if not 20 <= r.obs.tick < 35]
    assert joined.tick.tolist() == [r.obs.tick for r in kept]
    assert np.array_equal(joined.p, np.stack([r.obs.p for r in kept]))
    assert joined.u is not None and np.array_equal(joined.u, np.stack([r.u for r in kept]))
    assert joined.gaps == ((20, 34),) and joined.gap_ticks == 15
    first, second = joined.parts
    assert (first.path, first.part, first.first_tick, first.last_tick, first.joined_at) == (
        str(one), 1, 0, 19, None)  # fmt: skip
    assert (second.path, second.part, second.first_tick, second.last_tick, second.joined_at) == (
        str(two), 2, 35, TICKS - 1, 35)  # fmt: skip
    assert joined.incomplete_ticks == 0 and not joined.truncated


def test_a_later_part_alone_says_where_it_joined(tmp_path: Path, run) -> None:
    write_part(tmp_path / "p2.mcap", "r", run, range(35, TICKS), part=2)
    alone = read_run(tmp_path / "p2.mcap")
    (part,) = alone.parts
    assert part.part == 2 and part.joined_at == 35 and alone.tick[0] == 35 and alone.gaps == ()


def test_parts_that_share_ticks_are_refused_in_one_line(tmp_path: Path, run) -> None:
    write_part(tmp_path / "a.mcap", "r", run, range(0, 30))
    write_part(tmp_path / "b.mcap", "r", run, range(25, TICKS), part=2)
    with pytest.raises(UserError, match=r"overlaps .*a.mcap \(ticks 0-29\): not parts of one"):
        read_run(tmp_path / "a.mcap", tmp_path / "b.mcap")
    with pytest.raises(UserError, match="overlaps"):  # the same file twice
        read_run(tmp_path / "a.mcap", tmp_path / "a.mcap")


def test_files_of_two_runs_are_refused_in_one_line(tmp_path: Path, run) -> None:
    write_part(tmp_path / "a.mcap", "run-a", run, range(0, 20))
    write_part(tmp_path / "b.mcap", "run-b", run, range(30, TICKS), part=2)
    with pytest.raises(UserError, match=r"run 'run-b', not .* run 'run-a': not parts of one run"):
        read_run(tmp_path / "a.mcap", tmp_path / "b.mcap")


def config_of(loaded: LoadedScenario) -> RunConfig:
    return RunConfig(loaded, "lockstep", 1.0, 100.0, 100.0, 10.0, True)


def inbound(keys: Keys, key: str, message: Any) -> Inbound:
    payload = encode(message)
    return Inbound(key, decode(keys.kind_of(key), payload), payload, 0)


def test_a_recorder_that_joins_under_way_records_from_there_and_completes(
    tmp_path: Path, run, monkeypatch: pytest.MonkeyPatch
) -> None:
    loaded, records = run
    keys = Keys("r")
    path = tmp_path / "part2.mcap"
    with TraceWriter(path, keys, loaded, producer="test") as writer:
        recorder = Recorder(keys, config_of(loaded), writer, part=3)
        members = (WORLD, COORDINATOR, *(agent_name(i) for i in range(4)))
        for member in members:
            recorder.on_presence(Presence(member, True))
        handlers = recorder.handlers()
        sent: Counter[str] = Counter(key for key, _ in messages(keys, records, range(TICKS)))
        for key, message in messages(keys, records, range(40, TICKS)):
            handlers[message.kind](inbound(keys, key, message))
        assert recorder.continuation == (3, 40)
        # after its first JOIN_SETTLE_S the order is checked again: a tick that skips is refused
        monkeypatch.setattr("swarm.trace.recorder.time.monotonic",
                            lambda: recorder.settled_at + JOIN_SETTLE_S)  # fmt: skip
        with pytest.raises(Rejected, match=f"tick 70 after tick {TICKS - 1}"):
            recorder._check_tick(keys.state(), "state", 70)
        header = Header(TICKS - 1, records[-1].obs.t, WORLD, 0)
        assert recorder.on_end(End(header, TICKS, "complete", True)) == []  # tallies missing
        for member in members:
            own = {k: n for k, n in sent.items() if keys.owner_of(k) == member}
            out = recorder.on_tally(Tally(Header(TICKS - 1, 0.0, member, 0), own))
        # every key sent each tick holds ticks 40..59: sent - 40; the rest is not judged
        ((key, tally),) = out
        assert key == keys.tally(RECORDER) and tally.counts[keys.state()] == TICKS - 40
        assert recorder.shortfall() == []
    part = read_run(path)
    assert part.tick.tolist() == list(range(40, TICKS))
    assert part.parts[0].part == 3 and part.parts[0].joined_at == 40


def test_a_recorder_from_the_start_still_refuses_a_first_state_past_tick_0(run) -> None:
    loaded, _ = run
    keys = Keys("r")
    recorder = Recorder(keys, config_of(loaded), writer=None)  # type: ignore[arg-type]
    recorder.first_seen = True  # it saw tick 0 first
    with pytest.raises(Rejected, match="tick 5 after tick -1"):
        recorder._check_tick(keys.state(), "state", 5)


def test_the_world_goes_on_without_its_recorder_and_names_the_gap(run) -> None:
    loaded, _ = run
    world = World(Keys("r"), config_of(loaded), Counter())
    for member in (WORLD, "coordinator", RECORDER, *(agent_name(i) for i in range(4))):
        world.on_presence(Presence(member, True))
    assert world.ready()
    world.start(0.0)
    assert world.on_presence(Presence(RECORDER, False)) == []  # no end of the run
    assert world.ended is None and world.trace_gap() == (
        "the recorder left at tick 0 and none was back by the end")  # fmt: skip
    world.on_presence(Presence(RECORDER, True))
    assert world.trace_gap() == "the recorder left at tick 0, one joined at tick 0"
    world.on_presence(Presence(RECORDER, False))
    world.end(True, "complete")
    assert world.recorder_absent_at_end and not world.finished  # it stays for the grace


def test_a_recorder_behind_after_the_end_waits_while_messages_still_come(run) -> None:
    # Issue 29: a recorder that fell behind reads the world's end long before the agents'
    # tallies it queued after it; it gives up only after the peer timeout of silence.
    loaded, _ = run
    config = config_of(loaded)
    recorder = Recorder(Keys("r"), config, writer=None)  # type: ignore[arg-type]
    recorder.end = End(Header(0, 0.0, WORLD, 1), 1, "complete", True)
    recorder.end_seen_at = time.monotonic() - 10 * config.peer_timeout  # read long ago
    assert recorder.stalled(idle=0.0) is None  # but a message was just handled
    reason = recorder.stalled(idle=config.peer_timeout + 1.0)
    assert reason is not None and reason.startswith("after the end of the run still missing")


def test_the_world_waits_for_a_live_recorder_as_long_as_the_run_took(run) -> None:
    loaded, _ = run
    world = World(Keys("r"), config_of(loaded), Counter())
    for member in (WORLD, "coordinator", RECORDER, *(agent_name(i) for i in range(4))):
        world.on_presence(Presence(member, True))
    world.start(time.monotonic() - 100.0)  # a run of 100 s wall
    world.end(True, "complete")
    assert world.recorder_wait() >= world.config.peer_timeout + 100.0 - 1.0
    wait = world.recorder_wait()

    def ended_ago(seconds: float) -> None:  # the same run, ended that long ago
        world.started_at -= seconds - (time.monotonic() - world._ended_at)
        world._ended_at = time.monotonic() - seconds

    ended_ago(world.config.peer_timeout + 1.0)  # past the peer timeout: still waiting
    assert world.stalled(0.0) is None and not world.finished
    ended_ago(wait + 1.0)  # past the whole wait
    assert "did not confirm the end" in (world.stalled(0.0) or "")
