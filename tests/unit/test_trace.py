"""The trace: a simulate run read back bit for bit, its layout, bad files, and Ctrl-C."""

from __future__ import annotations

import dataclasses
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from swarm.cli import main
from swarm.config.errors import UserError
from swarm.config.scenario import load_scenario
from swarm.sim.reference import simulate
from swarm.sim.tracing import tick_messages
from swarm.trace.reader import read_run
from swarm.trace.scene import SCENE_UPDATE_JSONSCHEMA
from swarm.trace.writer import METADATA_NAME, TraceWriter
from swarm.wire.keys import Keys, topic_kind
from swarm.wire.members import COORDINATOR, agent_name
from swarm.wire.messages import DATA_KINDS, Fault, Header, Rk, State
from world.messages import sensing_robots

DURATION = 3.0  # s of paper-fig5: 300 ticks, enough for every channel and 7 scenes
RUN_ID = "trace-test"


@pytest.fixture(scope="module")
def trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("trace") / "fig5.mcap"
    args = ["simulate", "paper-fig5", "-o", str(path), "--duration", str(DURATION)]
    assert main([*args, "--run-id", RUN_ID, "--no-progress"]) == 0
    return path


def _check(schema: dict[str, Any], value: Any, where: str = "$") -> None:
    """Enough of JSON Schema for Foxglove's schemas: type, required, properties, items, oneOf."""
    types = {"object": dict, "array": list, "string": str, "boolean": bool}
    kind = schema.get("type")
    if kind in ("number", "integer"):
        assert isinstance(value, int | float) and not isinstance(value, bool), where
        assert kind == "number" or isinstance(value, int), where
    elif kind is not None:
        assert isinstance(value, types[kind]), f"{where}: expected {kind}"
    if "oneOf" in schema:
        assert any(option.get("const") == value for option in schema["oneOf"]), where
    if isinstance(value, dict):
        for key in schema.get("required", []):
            assert key in value, f"{where}: missing {key}"
        for key, item in value.items():
            assert key in schema["properties"], f"{where}: unknown {key}"
            _check(schema["properties"][key], item, f"{where}.{key}")
    if isinstance(value, list):
        for n, item in enumerate(value):
            _check(schema["items"], item, f"{where}[{n}]")


def test_positions_and_every_decoded_field_equal_the_reference_bit_for_bit(trace: Path) -> None:
    scenario = load_scenario("paper-fig5", duration=DURATION).scenario
    records = list(simulate(scenario))
    run = read_run(trace)
    assert run.n_ticks == len(records) == scenario.n_ticks
    assert (run.incomplete_ticks, run.invalid_messages, run.missing) == (0, 0, {})
    np.testing.assert_array_equal(run.tick, np.arange(len(records)))
    # array_equal on float64: equal bit for bit (no NaNs are involved)
    assert np.array_equal(run.p, np.stack([r.obs.p for r in records]))
    assert np.array_equal(run.v, np.stack([r.obs.v for r in records]))
    assert np.array_equal(run.t, np.array([r.obs.t for r in records]))
    assert np.array_equal(run.target_p, np.stack([r.obs.target_p for r in records]))
    assert np.array_equal(run.obstacle_p, np.stack([r.obs.obstacle_p for r in records]))
    assert np.array_equal(run.r_k, np.array([r.adaptation.r_k for r in records]))
    assert np.array_equal(run.r_alpha, np.array([r.adaptation.r_alpha for r in records]))
    assert np.array_equal(run.k_d, np.array([r.adaptation.k_d for r in records]))
    assert run.u is not None and np.array_equal(run.u, np.stack([r.u for r in records]))
    sensed = np.stack([r.obs.sensed.sum(axis=1) for r in records])
    assert run.sensed_count is not None and np.array_equal(run.sensed_count, sensed)
    # the robots move, so equality is not between two constant arrays
    assert not np.array_equal(run.p[0], run.p[-1])


def test_the_file_has_its_metadata_attachments_and_a_valid_scene_channel(trace: Path) -> None:
    with trace.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}
        scenes = [
            (schema, channel, message)
            for schema, channel, message in reader.iter_messages(topics=["/viz/scene"])
        ]
    meta = metadata[METADATA_NAME]
    assert meta["run_id"] == RUN_ID and meta["scenario"] == "paper-fig5"
    assert meta["robots"] == "4" and meta["obstacles"] == "4" and meta["producer"]
    config = json.loads(meta["config"])
    assert config["sim"]["duration"] == DURATION
    assert attachments["scenario.toml"].media_type == "application/toml"
    assert b"paper-fig5" in attachments["scenario.toml"].data
    assert json.loads(attachments["scenario.resolved.json"].data) == config
    every = round(config["trace"]["scene_period"] / config["sim"]["dt"])
    ticks = round(DURATION / config["sim"]["dt"])
    assert len(scenes) == -(-ticks // every)  # ticks 0, every, 2 every, ... below ticks
    schema, channel, _ = scenes[0]
    assert channel.message_encoding == "json"
    assert schema is not None and schema.name == "foxglove.SceneUpdate"
    assert schema.encoding == "jsonschema"
    assert json.loads(schema.data) == SCENE_UPDATE_JSONSCHEMA
    assert SCENE_UPDATE_JSONSCHEMA["title"] == "foxglove.SceneUpdate"
    for _, _, message in scenes:
        scene = json.loads(message.data)
        _check(SCENE_UPDATE_JSONSCHEMA, scene)
        ids = [entity["id"] for entity in scene["entities"]]
        assert ids == ["robots", "links", "obstacles", "target", "label"]
        assert len(scene["entities"][0]["spheres"]) == 4
    # The channel counts cover every channel: one message per tick on the state, obstacles and
    # command channels; sensing, repulsion and rk only in ticks in which a robot senses an
    # obstacle, and in this first half second none does (docs/protocol.md).
    run = read_run(trace, commands=False)
    assert run.u is None
    data = {k: n for k, n in run.channel_counts.items() if topic_kind(k)[1] in DATA_KINDS}
    keys = Keys(RUN_ID)
    topics = {keys.topic(k) for k in (keys.state(), keys.obstacles())}
    assert set(data) == topics | {keys.topic(keys.command(i)) for i in range(4)}
    assert topics == {"/world/state", "/world/obstacles"}
    assert set(data.values()) == {run.n_ticks}
    assert meta["implied_rk"] == "true"
    assert set(run.r_k.tolist()) == {config["controller"]["r0_alpha"]}


def _write_interleaved(path: Path, drop_rk_at: int, garbage_at: int) -> list[Any]:
    """A short trace written in shuffled order, as a recorder might receive it. Every robot
    senses every obstacle (a huge r^beta), so every tick has its rk message."""
    loaded = load_scenario("paper-fig5", ["controller.r_beta=1000.0"], duration=0.5)
    keys = Keys("shuffled")
    records = list(simulate(loaded.scenario))
    messages = [
        (key, message)
        for record in records
        for key, message in tick_messages(keys, record, 1_000, omit_rk=True)
        if not (isinstance(message, Rk) and message.header.tick == drop_rk_at)
    ]
    random.Random(7).shuffle(messages)
    with TraceWriter(path, keys, loaded, producer="test") as writer:
        for n, (key, message) in enumerate(messages):
            writer.write(key, message, log_ns=2_000 + n)
            if n == garbage_at:
                writer.write_raw(keys.state(), b"\xc1 not msgpack", 1_000)
    return records


def test_messages_are_aligned_by_tick_not_by_file_order(tmp_path: Path) -> None:
    path = tmp_path / "shuffled.mcap"
    records = _write_interleaved(path, drop_rk_at=10, garbage_at=5)
    run = read_run(path)
    kept = [r for r in records if r.obs.tick != 10]
    assert run.tick.tolist() == [r.obs.tick for r in kept]
    assert np.array_equal(run.p, np.stack([r.obs.p for r in kept]))
    assert np.array_equal(run.u, np.stack([r.u for r in kept]))
    assert run.incomplete_ticks == 1  # tick 10 has a state but no rk
    assert run.invalid_messages == 1


def _rk_trace(path: Path, omit_rk: bool, mode: str) -> list[Any]:
    """paper-fig5's first 0.3 s, in which no robot senses anything."""
    loaded = load_scenario("paper-fig5", duration=0.3)
    keys = Keys("implied")
    records = list(simulate(loaded.scenario))
    with TraceWriter(path, keys, loaded, producer="test", extra_metadata={"mode": mode}) as w:
        for record in records:
            for key, message in tick_messages(keys, record, 1, omit_rk):
                w.write(key, message)
    return records


def test_an_omitted_rk_is_read_as_eq_19_with_an_empty_sum(tmp_path: Path) -> None:
    records = _rk_trace(tmp_path / "implied.mcap", omit_rk=True, mode="lockstep")
    run = read_run(tmp_path / "implied.mcap")
    assert not any(topic.endswith("/rk") for topic in run.channel_counts)
    assert run.n_ticks == len(records) and run.incomplete_ticks == 0
    assert np.array_equal(run.r_alpha, np.array([r.adaptation.r_alpha for r in records]))
    assert np.array_equal(run.k_d, np.array([r.adaptation.k_d for r in records]))
    assert run.sensed_count is not None and not run.sensed_count.any()


def test_without_implied_rk_a_tick_lacking_rk_is_incomplete(tmp_path: Path) -> None:
    # A realtime trace never omits r_k: a state without its rk is not filled in.
    _rk_trace(tmp_path / "realtime.mcap", omit_rk=True, mode="realtime")
    with pytest.raises(UserError, match="no tick has both a world state and an rk message"):
        read_run(tmp_path / "realtime.mcap")


def _coordinator_loss_trace(path: Path, held_from: int | None) -> list[Any]:
    """paper-fig5 with every robot sensing (r_k every tick) and its coordinator killed after
    tick 9: no rk from tick 10 to 20; the world's state says so from tick 12 on, the agents'
    ``held`` events (``held_from``, or none) and ``resumed`` at 21 say when they held."""
    loaded = load_scenario("paper-fig5", ["controller.r_beta=1000.0"], duration=0.3)
    keys = Keys("coordinator-loss")
    records = list(simulate(loaded.scenario))
    with TraceWriter(path, keys, loaded, producer="test") as writer:
        for record in records:
            tick = record.obs.tick
            for key, message in tick_messages(keys, record, 1, omit_rk=False):
                if isinstance(message, Rk) and 10 <= tick <= 20:
                    continue
                if isinstance(message, State) and 12 <= tick <= 20:
                    message = dataclasses.replace(message, coordinator=False)
                writer.write(key, message)
            events = {held_from: "held", 21: "resumed"} if held_from is not None else {}
            if tick in events:
                for i in range(4):
                    header = Header(tick, record.obs.t, agent_name(i), 1)
                    fault = Fault(header, COORDINATOR, events[tick], 0.5, 0.0)
                    writer.write(keys.fault(agent_name(i)), fault)
    return records


def test_the_ticks_an_agent_held_before_the_world_noticed_have_the_held_r_k(
    tmp_path: Path,
) -> None:
    records = _coordinator_loss_trace(tmp_path / "held.mcap", held_from=10)
    run = read_run(tmp_path / "held.mcap")
    assert run.tick.tolist() == list(range(len(records))) and run.incomplete_ticks == 0
    last_before = records[9].adaptation.r_k
    assert (run.r_k[10:21] == last_before).all()  # held from the agents' notice on
    assert run.r_k[21] == records[21].adaptation.r_k  # and the restarted one's after


def test_without_the_agents_held_events_the_unnoticed_ticks_are_incomplete(
    tmp_path: Path,
) -> None:
    # Only the world's state says when the coordinator was lost: ticks 10 and 11 have no r_k.
    _coordinator_loss_trace(tmp_path / "unnoticed.mcap", held_from=None)
    run = read_run(tmp_path / "unnoticed.mcap")
    assert 10 not in run.tick and 11 not in run.tick and run.incomplete_ticks == 2
    assert 12 in run.tick


def test_a_trace_of_another_schema_is_one_line_user_error(tmp_path: Path) -> None:
    loaded = load_scenario("paper-fig5", duration=0.02)
    with TraceWriter(tmp_path / "old.mcap", Keys("old"), loaded, producer="test",
                     extra_metadata={"schema_version": "1"}) as writer:  # fmt: skip
        for record in simulate(loaded.scenario):
            for key, message in tick_messages(writer.keys, record, 1, omit_rk=True):
                writer.write(key, message)
    with pytest.raises(UserError, match="written with message schema 1; this swarm reads"):
        read_run(tmp_path / "old.mcap")


def test_a_state_for_a_tick_seen_twice_keeps_the_first(tmp_path: Path) -> None:
    path = tmp_path / "dup.mcap"
    loaded = load_scenario("paper-fig5", duration=0.02)
    keys = Keys("dup")
    records = list(simulate(loaded.scenario))
    with TraceWriter(path, keys, loaded, producer="test") as writer:
        for record in records:
            for key, message in tick_messages(keys, record, 1, omit_rk=True):
                writer.write(key, message)
        first = records[0].obs
        h = Header(0, 0.0, "world", 1)
        writer.write(
            keys.state(),
            State(h, first.p + 1.0, first.v, first.target_p, first.target_v, sensing_robots(first)),
        )
    run = read_run(path)
    assert run.duplicate_messages == 1
    assert np.array_equal(run.p[0], first.p)


def test_a_truncated_file_is_read_up_to_its_last_whole_record(trace: Path, tmp_path: Path) -> None:
    data = trace.read_bytes()
    whole = read_run(trace)
    assert not whole.truncated
    for size in (4, 100):  # nothing readable: one line
        cut = tmp_path / f"cut{size}.mcap"
        cut.write_bytes(data[:size])
        with pytest.raises(UserError) as caught:
            read_run(cut)
        assert "\n" not in str(caught.value) and str(cut) in str(caught.value)
    # The footer cut off (a writer killed after its last flush): every tick is there.
    cut = tmp_path / "cut-footer.mcap"
    cut.write_bytes(data[:-10])
    run = read_run(cut)
    assert run.truncated and run.n_ticks == whole.n_ticks
    # Half a record and then a valid summary: what an interrupt inside the writer leaves.
    for size in (300, len(data) // 3, len(data) // 2):
        spliced = tmp_path / f"spliced{size}.mcap"
        spliced.write_bytes(data[:size] + data[-2000:])
        with pytest.raises(UserError):
            read_run(spliced)


@pytest.mark.parametrize(
    "content",
    [
        b"",
        b"garbage, not MCAP\n" * 10,
        b"\x89MCAP0\r\n" + bytes(range(256)) * 4,
        b"\x89MCAP0\r\n\x06" + (2**63).to_bytes(8, "little") + bytes(64),
    ],
    ids=["empty", "text", "magic-then-noise", "huge-length"],
)
def test_garbage_is_one_line_user_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(UserError) as caught:
        read_run(path)
    assert "\n" not in str(caught.value)


def test_an_mcap_file_that_is_not_a_swarm_trace_is_a_user_error(tmp_path: Path) -> None:
    path = tmp_path / "other.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        channel = writer.register_channel("/chatter", "json", 0)
        writer.add_message(channel, log_time=1, data=b"{}", publish_time=1)
        writer.finish()
    with pytest.raises(UserError, match="not a swarm trace"):
        read_run(path)
    with pytest.raises(UserError, match=r"(?i)no such file"):
        read_run(tmp_path / "missing.mcap")


def test_swarm_analyze_on_a_bad_file_prints_one_line_and_exits_2(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(b"\x89MCAP0\r\n\x01")
    done = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "analyze", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert done.stdout == "" and done.stderr.count("\n") == 1
    assert done.stderr.startswith("swarm: error:")


def test_ctrl_c_mid_run_leaves_a_readable_trace(tmp_path: Path) -> None:
    path = tmp_path / "interrupted.mcap"
    # A full-length run (60,000 ticks): it cannot finish before the signal arrives.
    cmd = [sys.executable, "-m", "swarm.cli", "simulate", "paper-fig5", "-o", str(path)]
    proc = subprocess.Popen(
        [*cmd, "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        # Synchronise on the file: the writer has flushed its first chunks (MCAP chunks are
        # ~1 MB), so the run is well under way. Poll, with a generous overall limit.
        deadline = time.monotonic() + 120
        while not (path.exists() and path.stat().st_size > 2_000_000):
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "the trace never grew"
            time.sleep(0.02)  # polling interval, not synchronisation
        os.kill(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr
    run = read_run(path)
    assert 0 < run.n_ticks < 60_000
    assert run.tick.tolist() == list(range(run.n_ticks))
    assert run.incomplete_ticks == 0  # the run stops between ticks, never inside one
