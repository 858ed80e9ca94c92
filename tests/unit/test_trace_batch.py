"""The trace written a block of ticks at a time holds what the per-tick writer writes: the
templates' bytes are the codec's, the block summaries and poses are the per-tick ones, and a
whole trace is the same message for message (swarm.trace.wire_batch, swarm.sim.tracing)."""

from __future__ import annotations

import io
import itertools
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import orjson
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from mcap.reader import SeekingReader, make_reader
from mcap.stream_reader import StreamReader

from agent.messages import command_message, repulsion_message
from coordinator.messages import rk_message
from swarm.channel.model import rk_omitted
from swarm.config.scenario import load_scenario, with_network_flags
from swarm.equations.adaptation import Adaptation
from swarm.equations.forces import ObstacleForce
from swarm.equations.world_model import Observation
from swarm.sim.reference import simulate
from swarm.sim.trace_process import TraceJob, TraceProcess
from swarm.sim.tracing import BlockWriter, TickBlock, scene_every, write_reference_tick
from swarm.trace.graph import distance_matrix
from swarm.trace.mcap_writer import McapWriter, message_records
from swarm.trace.plottable import (
    Constants,
    TicksView,
    TickView,
    block_poses,
    block_poses_json,
    block_summaries,
    robot_poses,
    tick_summary,
)
from swarm.trace.reader import read_run
from swarm.trace.wire_batch import WireTemplates, f64_bytes
from swarm.trace.writer import TraceWriter
from swarm.wire.keys import Keys
from swarm.wire.messages import encode
from world.messages import world_messages

KEYS = Keys("batch")
floats = st.floats(allow_nan=False, allow_infinity=False, width=64)
ticks = st.integers(0, 2**40)
stamps = st.integers(0, 2**64 - 1)
times = st.floats(0, 1e9, allow_nan=False)


def _arrays(
    shape: tuple[int, ...], elements: st.SearchStrategy[float] = floats
) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.float64, shape, elements=elements)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 130), ticks, times, stamps, st.data())
def test_command_repulsion_and_rk_templates_are_the_codecs_bytes(
    n: int, tick: int, t: float, stamp: int, data: st.DataObject
) -> None:
    templates = WireTemplates(n)
    pieces = templates.tick(tick, t, stamp)
    u = data.draw(_arrays((n, 2)))
    want = [encode(command_message(KEYS, tick, t, i, u[i], stamp)[1]) for i in range(n)]
    assert templates.commands(pieces, f64_bytes(u)) == want

    force = ObstacleForce(np.zeros((n, 2)), data.draw(_arrays((n,))), data.draw(_arrays((n,))))
    robots = sorted(data.draw(st.sets(st.integers(0, n - 1))))
    sensing = data.draw(st.integers(0, 2**33))
    want = [encode(repulsion_message(KEYS, tick, t, i, force, i, sensing, stamp)[1])
            for i in robots]  # fmt: skip
    assert templates.repulsions(pieces, robots, force.magnitude_sum, force.count, sensing) == want

    adaptation = Adaptation(data.draw(floats), data.draw(floats), data.draw(floats))
    want_rk = encode(rk_message(KEYS, tick, t, adaptation, stamp)[1])
    assert templates.rk(pieces, adaptation.r_k, adaptation.r_alpha, adaptation.k_d) == want_rk


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.integers(0, 12), ticks, times, stamps, st.data())
def test_state_sensing_and_obstacles_templates_are_the_codecs_bytes(
    n: int, m: int, tick: int, t: float, stamp: int, data: st.DataObject
) -> None:
    sensed = data.draw(hnp.arrays(bool, (n, m)))
    obs = Observation(tick, t, data.draw(_arrays((n, 2))), data.draw(_arrays((n, 2))),
                      data.draw(_arrays((2,))), data.draw(_arrays((2,))),
                      data.draw(_arrays((m, 2))), data.draw(_arrays((m, 2))), sensed)  # fmt: skip
    want = [encode(message) for _, message in world_messages(KEYS, obs, stamp)]
    templates = WireTemplates(n)
    pieces = templates.tick(tick, t, stamp)
    rows = np.flatnonzero(sensed.any(axis=1)).tolist()
    vectors = (f64_bytes(x) for x in (obs.p, obs.v, obs.target_p, obs.target_v))
    got = [templates.state(pieces, *vectors, rows)]
    for i in rows:
        ids = np.flatnonzero(sensed[i])
        got.append(templates.sensing(pieces, i, ids, obs.obstacle_p[ids], obs.obstacle_v[ids]))
    got.append(templates.obstacles(pieces, f64_bytes(obs.obstacle_p), f64_bytes(obs.obstacle_v)))
    assert got == want


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 12), st.integers(1, 30), st.integers(0, 4), st.data())
def test_block_summaries_and_poses_are_the_per_tick_ones_byte_for_byte(
    b: int, n: int, m: int, data: st.DataObject
) -> None:
    coordinates = st.floats(-1e4, 1e4, allow_nan=False)
    # positions on a coarse grid as well, so that robots coincide and links repeat
    grid = st.sampled_from([0.0, 1.0, 2.5, 30.0])
    p = data.draw(st.one_of(_arrays((b, n, 2), coordinates), _arrays((b, n, 2), grid)))
    view = TicksView(
        np.arange(b) + data.draw(st.integers(0, 10**6)),
        np.sort(data.draw(_arrays((b,), st.floats(0, 1e6)))),
        p, data.draw(_arrays((b, n, 2), coordinates)), data.draw(_arrays((b, n, 2), coordinates)),
        data.draw(hnp.arrays(np.int64, (b, n), elements=st.integers(0, m))),
        data.draw(_arrays((b, m, 2), coordinates)), data.draw(_arrays((b, 2), coordinates)),
        data.draw(_arrays((b,), floats)), data.draw(_arrays((b,), st.floats(0, 5e3))),
        data.draw(_arrays((b,), floats)),
    )  # fmt: skip
    constants = Constants(7.0, 3.0, 1.0)
    per_tick = [
        tick_summary(TickView(int(view.tick[k]), float(view.t[k]), view.p[k], view.v[k],
                              view.u[k], view.sensed[k], view.obstacle_p[k], view.target_p[k],
                              float(view.r_k[k]), float(view.r_alpha[k]), float(view.k_d[k])),
                     constants)
        for k in range(b)
    ]  # fmt: skip
    dumps = [orjson.dumps(s, option=orjson.OPT_SERIALIZE_NUMPY) for s in per_tick]
    assert [orjson.dumps(s) for s in block_summaries(view, constants)] == dumps
    poses = [orjson.dumps(robot_poses(float(view.t[k]), view.p[k], view.v[k])) for k in range(b)]
    assert [orjson.dumps(pose) for pose in block_poses(view)] == poses
    assert block_poses_json(view) == poses


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 3), st.integers(1, 60), st.data())
def test_the_mirrored_distance_matrix_is_the_full_one(b: int, n: int, data: st.DataObject) -> None:
    p = data.draw(_arrays((b, n, 2), st.floats(-1e100, 1e100, allow_nan=False)))
    diff = p[:, :, None, :] - p[:, None, :, :]
    full = np.hypot(diff[..., 0], diff[..., 1])
    full[:, np.arange(n), np.arange(n)] = np.inf
    assert np.array_equal(distance_matrix(p), full)
    assert np.array_equal(distance_matrix(p[0]), full[0])


def _messages(path: Path) -> list[tuple[str, int, int, int, bytes]]:
    with path.open("rb") as f:
        return [(c.topic, m.sequence, m.log_time, m.publish_time, m.data)
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]  # fmt: skip


@pytest.mark.parametrize(
    ("latency", "first", "shift"),
    [([], 12_500, 0), (["state=3ticks+-2ticks,loss=0.2"], 12_500, 0), ([], 100, 0),
     ([], 100, 65_300)],
)  # fmt: skip
def test_a_block_written_trace_holds_the_per_tick_writers_messages(
    tmp_path: Path, latency: list[str], first: int, shift: int
) -> None:
    # paper-fig5's robots sense obstacles from ~125 s: ticks 12,500-12,800 have sensing,
    # repulsions and r_k messages besides the state, the commands and the scenes; with a
    # channel model every robot sends a repulsion and r_k goes every tick. Ticks 100-400
    # cross 128 and 256, where a tick's msgpack integer grows (shifted: 65,536)
    loaded = with_network_flags(load_scenario("paper-fig5"), latency, seed=1)
    scenario = loaded.scenario
    every, omit_rk = scene_every(scenario), rk_omitted("lockstep", scenario)
    assert omit_rk == (not latency)
    records = list(itertools.islice(simulate(scenario, n_ticks=first + 300), first, None))
    records = [replace(r, obs=replace(r.obs, tick=r.obs.tick + shift)) for r in records]
    assert first > 1_000 or not any(r.obs.sensed.any() for r in records)
    assert first < 1_000 or any(r.obs.sensed.any() for r in records)
    stamps = [1_765_000_000_000_000_000 + 997 * k for k in range(len(records))]
    with TraceWriter(tmp_path / "tick.mcap", KEYS, loaded, producer="test") as writer:
        for record, stamp in zip(records, stamps, strict=True):
            write_reference_tick(writer, record, scenario, every, omit_rk, stamp)
    with TraceWriter(tmp_path / "block.mcap", KEYS, loaded, producer="test") as writer:
        blocks = BlockWriter(writer, scenario, every, omit_rk)
        for first in range(0, len(records), 64):  # the last block is a short one
            blocks.write(TickBlock.of(records[first : first + 64], stamps[first : first + 64]))
    assert _messages(tmp_path / "block.mcap") == _messages(tmp_path / "tick.mcap")


def test_simulate_into_an_unwritable_path_is_one_line_and_exit_2(tmp_path: Path) -> None:
    # the trace is opened by the writer process: its error comes back to the command
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    # the whole run: long enough for the writer process (record.PROCESS_ROBOT_TICKS)
    cmd = [sys.executable, "-m", "swarm.cli", "simulate", "paper-fig5"]
    done = subprocess.run([*cmd, "-o", str(blocker / "t.mcap"), "--no-progress"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("swarm: error:")
    assert done.stderr.endswith("t.mcap: File exists\n")  # mkdir of the parent: a file


def test_a_trace_process_killed_parent_leaves_a_whole_trace(tmp_path: Path) -> None:
    # the writer reads until its pipe closes, so a parent's end (here: the blocks simply
    # stop) is a trace whose last tick is whole
    loaded = load_scenario("paper-fig5", duration=1.0)
    path = tmp_path / "t.mcap"
    records = list(simulate(loaded.scenario))
    job = TraceJob(str(path), "killed", loaded, "test", {})
    process = TraceProcess(job)
    process.write(TickBlock.of(records[:60], list(range(60))))
    process.close()
    run = read_run(path)
    assert run.tick.tolist() == list(range(60)) and run.incomplete_ticks == 0


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.booleans(), st.integers(0, 2), st.integers(0, 2**40),
                       st.binary(min_size=1, max_size=40)), max_size=60),
    st.integers(64, 2048),
)  # fmt: skip
def test_records_built_as_arrays_read_back_as_the_messages_written_one_by_one(
    written: list[tuple[bool, int, int, bytes]], chunk_size: int
) -> None:
    # each item: as a bulk record (add_records, the three channels at once) or a message
    def read(bulk_allowed: bool) -> list[tuple[int, int, bytes, int, int]]:
        buffer = io.BytesIO()
        writer = McapWriter(buffer, profile="", library="test", chunk_size=chunk_size)
        channels = np.array([writer.register_channel(f"/c{k}", "msgpack", 0) for k in range(3)])
        sequence = 0
        for bulk, k, log_time, data in written:
            if bulk and bulk_allowed:
                payloads = np.frombuffer(data * 3, np.uint8).reshape(1, 3, -1)
                sequences = np.arange(sequence, sequence + 3)[None]
                records = message_records(channels, sequences, np.array([log_time]),
                                          np.array([log_time + 7]), payloads)  # fmt: skip
                offsets = np.arange(3) * records.shape[2]
                writer.add_records(channels, log_time, records[0].tobytes(), offsets)
            elif bulk:
                for c in range(3):
                    writer.add_message(channels[c], log_time, data, log_time + 7, sequence + c)
            else:
                writer.add_message(channels[k], log_time, data, log_time + 7, sequence)
            sequence += 3 if bulk else 1
        writer.finish()
        raw = buffer.getvalue()
        assert sum(1 for _ in StreamReader(io.BytesIO(raw), validate_crcs=True).records)
        reader = SeekingReader(io.BytesIO(raw), validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        got = [(ch.id, m.log_time, m.data, m.publish_time, m.sequence)
               for _, ch, m in reader.iter_messages(log_time_order=False)]  # fmt: skip
        assert summary.statistics.message_count == len(got)
        counts = summary.statistics.channel_message_counts
        assert sum(counts.values()) == len(got)
        # the message indexes: every channel's messages in time order
        for c in range(3):
            topic = [m.log_time for _, _, m in reader.iter_messages(topics=[f"/c{c}"])]
            assert topic == sorted(x[1] for x in got if x[0] == channels[c])
        return got

    assert read(bulk_allowed=True) == read(bulk_allowed=False)
