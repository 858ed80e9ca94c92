"""Traces for Foxglove (issue 17), read back with the ``mcap`` package, from real runs:
``swarm simulate`` and a lockstep ``swarm run`` (its n + 4 processes), each started here as a
subprocess with its own run id.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

SWARM = [sys.executable, "-m", "swarm.cli"]
RUN_TIMEOUT_S = 180
DURATION = "2"


def _run(args: list[str], quiet: bool = True) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        [*SWARM, *args, *(["--no-progress"] if quiet else [])],
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
    )
    assert done.returncode == 0, done.stderr
    return done


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "sim.mcap"
    _run(
        ["simulate", "paper-fig5", "--duration", DURATION, "--run-id", "fox-sim-a", "-o", str(out)]
    )
    return out


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "run.mcap"
    _run(["run", "paper-fig5", "--duration", DURATION, "--run-id", "fox-run-b", "-o", str(out),
          "--no-analysis"])  # fmt: skip
    return out


def _metadata(path: Path) -> dict[str, str]:
    with path.open("rb") as f:
        return next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "swarm.run")


def _messages(path: Path) -> list[tuple[object, object, object]]:
    with path.open("rb") as f:
        return list(make_reader(f).iter_messages(log_time_order=False))


@pytest.mark.timeout(RUN_TIMEOUT_S * 2)
@pytest.mark.parametrize("which", ["simulated", "lockstep"])
def test_log_time_is_the_sim_time_of_the_tick(which: str, request: pytest.FixtureRequest) -> None:
    import msgpack

    path: Path = request.getfixturevalue(which)
    assert _metadata(path)["timeline"] == "sim"
    checked = 0
    for _schema, channel, message in _messages(path):
        if channel.message_encoding != "msgpack":  # type: ignore[attr-defined]
            continue
        header = msgpack.unpackb(message.data)  # type: ignore[attr-defined]
        assert message.log_time == round(header["t"] * 1e9)  # type: ignore[attr-defined]
        assert message.publish_time == header["stamp_ns"]  # type: ignore[attr-defined]
        checked += 1
    assert checked > 200


def _topics(path: Path) -> list[str]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return sorted(c.topic for c in summary.channels.values())


@pytest.mark.timeout(RUN_TIMEOUT_S * 2)
def test_two_runs_with_different_run_ids_have_the_same_topics(
    simulated: Path, lockstep: Path, tmp_path: Path
) -> None:
    other = tmp_path / "other.mcap"
    _run(["simulate", "paper-fig5", "--duration", DURATION, "--run-id", "fox-sim-z", "-o",
          str(other)])  # fmt: skip
    assert _topics(simulated) == _topics(other)
    assert "/world/state" in _topics(simulated) and "/agent/3/command" in _topics(simulated)
    for path, run_id in ((simulated, "fox-sim-a"), (lockstep, "fox-run-b")):
        assert not any(run_id in topic for topic in _topics(path))
        meta = _metadata(path)
        assert meta["run_id"] == run_id and meta["key_prefix"] == f"swarm/{run_id}"
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        for channel in summary.channels.values():
            assert channel.metadata["run_id"] == run_id
            if channel.message_encoding == "msgpack":
                assert channel.metadata["key"] == f"swarm/{run_id}{channel.topic}"
    # the lockstep run's wire channels are the simulate run's
    wire = {t for t in _topics(simulated) if not t.startswith(("/viz", "/swarm", "/log"))}
    assert wire <= set(_topics(lockstep))


def test_a_format_2_trace_with_run_id_topics_still_reads_and_compares(
    simulated: Path, tmp_path: Path
) -> None:
    """A trace written before stable topics: the same records, topics swarm/<run>/..."""
    from mcap.writer import Writer

    from swarm.trace.reader import read_run

    old = tmp_path / "old.mcap"
    meta = _metadata(simulated)
    prefix = meta["key_prefix"]
    with simulated.open("rb") as f, old.open("wb") as out:
        reader = make_reader(f)
        writer = Writer(out)
        writer.start()
        writer.add_metadata("swarm.run", {**meta, "trace_format": "2"})
        ids: dict[int, int] = {}
        for _schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "msgpack":
                continue
            if channel.id not in ids:
                ids[channel.id] = writer.register_channel(
                    prefix + channel.topic, "msgpack", 0, {"kind": channel.metadata["kind"]}
                )
            writer.add_message(ids[channel.id], message.log_time, message.data,
                               message.publish_time, message.sequence)  # fmt: skip
        writer.finish()
    a, b = read_run(simulated), read_run(old)
    assert a.n_ticks == b.n_ticks > 100
    assert (a.p == b.p).all() and (a.r_k == b.r_k).all()
    done = _run(["compare", str(simulated), str(old), "--json"], quiet=False)
    body = json.loads(done.stdout)
    assert body["common_ticks"] == body["ticks_a"] == body["ticks_b"] > 0
    assert body["position"]["max"] == 0.0


def test_topic_kind_reads_stable_and_run_id_topics() -> None:
    from swarm.wire.keys import Keys, topic_kind

    keys = Keys("r-1")
    for key in (keys.state(), keys.command(3), keys.sensing(0), keys.net("agent/2"), keys.rk()):
        kind = keys.kind_of(key)
        assert kind is not None
        assert topic_kind(keys.topic(key)) == (None, kind)
        assert topic_kind(key) == ("r-1", kind)
    assert keys.topic(keys.command(3)) == "/agent/3/command"
    assert topic_kind("/swarm/summary") == (None, None)
    assert topic_kind("other/r-1/world/state") == (None, None)


def _typed(path: Path) -> dict[str, list[tuple[dict[str, object], dict[str, object], int]]]:
    """topic -> [(schema, message, log_time)] of every JSON channel."""
    out: dict[str, list[tuple[dict[str, object], dict[str, object], int]]] = {}
    for schema, channel, message in _messages(path):
        if channel.message_encoding == "json":  # type: ignore[attr-defined]
            assert schema is not None and schema.encoding == "jsonschema"  # type: ignore[attr-defined]
            out.setdefault(channel.topic, []).append(  # type: ignore[attr-defined]
                (json.loads(schema.data), json.loads(message.data), message.log_time)  # type: ignore[attr-defined]
            )
    return out


@pytest.mark.timeout(RUN_TIMEOUT_S * 2)
@pytest.mark.parametrize("which", ["simulated", "lockstep"])
def test_every_typed_channel_validates_against_its_schema(
    which: str, request: pytest.FixtureRequest
) -> None:
    import jsonschema

    path: Path = request.getfixturevalue(which)
    typed = _typed(path)
    assert {"/viz/scene", "/swarm/summary", "/viz/robots", "/tf"} <= set(typed)
    for topic, messages in typed.items():
        schema = messages[0][0]
        validator = jsonschema.Draft202012Validator(schema)
        assert schema["title"] in ("foxglove.SceneUpdate", "foxglove.PosesInFrame",
                                   "foxglove.Log", "swarm.TickSummary",
                                   "foxglove.FrameTransforms"), topic  # fmt: skip
        for _schema, message, _log_time in messages:
            validator.validate(message)
    ticks = round(float(DURATION) / 0.01)
    assert len(typed["/swarm/summary"]) == len(typed["/viz/robots"]) == ticks
    assert all(len(m["poses"]) == 4 for _, m, _ in typed["/viz/robots"])  # type: ignore[arg-type]


@pytest.mark.timeout(RUN_TIMEOUT_S * 2)
def test_the_summary_holds_what_analyze_plots_and_lockstep_writes_the_same(
    simulated: Path, lockstep: Path
) -> None:
    import numpy as np

    from swarm.analysis.metrics import tick_series
    from swarm.trace.reader import read_run

    summaries = [m for _, m, _ in _typed(simulated)["/swarm/summary"]]
    run = read_run(simulated)
    series = tick_series(run, 1.0)
    assert [s["tick"] for s in summaries] == run.tick.tolist()
    assert np.array_equal([s["r_k"] for s in summaries], run.r_k)
    assert np.array_equal([s["min_robot_distance"] for s in summaries],
                          series.min_robot_distance)  # fmt: skip
    assert np.allclose([s["min_obstacle_distance"] for s in summaries],
                       series.min_obstacle_distance, rtol=0, atol=1e-12)  # fmt: skip
    assert [s["components"] for s in summaries] == series.components.tolist()
    assert np.array_equal([s["robots"]["x"] for s in summaries], run.p[:, :, 0])  # type: ignore[index]
    # the recorder assembles each lockstep tick from its messages: the same summary
    recorded = sorted(((m["tick"], m) for _, m, _ in _typed(lockstep)["/swarm/summary"]),
                      key=lambda tm: tm[0])  # type: ignore[arg-type,return-value]  # fmt: skip
    assert [m for _, m in recorded] == summaries


@pytest.mark.timeout(RUN_TIMEOUT_S * 2)
def test_the_log_channel_holds_every_nodes_start_and_stop_lines(lockstep: Path) -> None:
    logs = [m for _, m, _ in _typed(lockstep)["/log"]]
    lines: dict[str, list[str]] = {}
    for entry in logs:
        lines.setdefault(str(entry["name"]), []).append(str(entry["message"]))
    agents = [f"agent#{k}" for k in range(4)]
    assert set(lines) == {"router", "world", "coordinator", "recorder", *agents}
    assert any("router listening on" in text for text in lines["router"])
    starts_stops = {
        "world": ("waiting for 4 agents", "ticks in"),
        "coordinator": ("up for 4 robots", "done;"),
        "recorder": ("recording run fox-run-b", "recorded "),
        **{agent: ("claimed robot slot", "done;") for agent in agents},
    }
    for name, (start, stop) in starts_stops.items():
        assert start in lines[name][0], (name, lines[name])
        assert any(stop in text for text in lines[name][1:]), (name, lines[name])
    assert {entry["level"] for entry in logs} == {2}  # INFO: nothing failed


@pytest.mark.timeout(RUN_TIMEOUT_S * 2)
def test_the_frames_the_view_follows_ride_on_the_swarm_and_on_each_robot(
    simulated: Path, lockstep: Path
) -> None:
    """/tf, with each scene: world -> swarm at the centroid, world -> robot_i at robot i."""
    import numpy as np

    from swarm.trace.reader import read_run

    typed = _typed(simulated)
    frames = typed["/tf"]
    assert [t for *_, t in frames] == [t for *_, t in typed["/viz/scene"]]  # the same instants
    run = read_run(simulated)
    for _schema, message, log_time in frames:
        k = int(np.searchsorted(run.t, log_time / 1e9 - 1e-9))
        transforms = {f["child_frame_id"]: f for f in message["transforms"]}
        assert set(transforms) == {"swarm", "robot_0", "robot_1", "robot_2", "robot_3"}
        assert all(f["parent_frame_id"] == "world" for f in transforms.values())
        centre = transforms["swarm"]["translation"]
        assert [centre["x"], centre["y"]] == pytest.approx(run.p[k].mean(axis=0).tolist())
        robot = transforms["robot_2"]["translation"]
        assert [robot["x"], robot["y"]] == run.p[k, 2].tolist()
        assert transforms["swarm"]["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    # the recorder draws the same frames from the wire as the reference does
    assert [m for _, m, _ in _typed(lockstep)["/tf"]] == [m for _, m, _ in frames]


def test_the_layout_names_only_topics_and_fields_a_trace_has(
    simulated: Path, lockstep: Path
) -> None:
    """Every message path of docs/foxglove-layout.json resolves in a recorded trace."""
    layout = json.loads((Path(__file__).parents[2] / "docs/foxglove-layout.json").read_text())
    configs = layout["configById"]
    assert {key.split("!")[0] for key in configs} == {"3D", "Plot", "RosOut"}
    summary = _typed(lockstep)["/swarm/summary"][0][1]
    plotted = {s["value"] for c in configs.values() for s in c.get("paths", [])}
    # what a researcher opens first: r_k^alpha, the closest pair, the components
    first_plots = {"r_k", "min_robot_distance", "components"}
    assert {f"/swarm/summary.{field}" for field in first_plots} <= plotted
    topics = set(_topics(lockstep))
    for key, config in configs.items():
        if key.startswith("Plot!"):
            for series in config["paths"]:
                topic, field = series["value"].split(".", 1)
                assert topic in topics and field in summary, series["value"]
        elif key.startswith("3D!"):
            assert set(config["topics"]) <= topics
            # the view follows a frame the trace has: the swarm's centroid
            assert config["followMode"] == "follow-position" and config["followTf"] == "swarm"
            first = _typed(lockstep)["/tf"][0][1]
            assert config["followTf"] in {f["child_frame_id"] for f in first["transforms"]}
        else:
            assert config["topicToRender"] in topics


def test_a_lockstep_tick_summary_needs_every_message_in_any_order() -> None:
    """TickParts (the recorder's per-tick assembly) over shuffled messages of reference ticks
    that sense something: no view until the last one is in, then the reference's view."""
    import random

    import numpy as np

    from swarm.config.scenario import load_scenario
    from swarm.equations.adaptation import unsensed
    from swarm.sim.reference import simulate
    from swarm.sim.tracing import tick_messages, tick_view
    from swarm.trace.recorder import TickParts
    from swarm.wire.keys import Keys

    scenario = load_scenario("paper-fig5", duration=0.05, overrides=["controller.r_beta=300.0"])
    records = list(simulate(scenario.scenario))
    nothing = unsensed(scenario.scenario.controller)
    rng = random.Random(5)
    for record in records:
        messages = [m for _, m in tick_messages(Keys("x"), record, 1, omit_rk=True)]
        assert len(messages) > 7  # sensing, repulsions and rk too
        rng.shuffle(messages)
        parts = TickParts(4, scenario.scenario.robots.mass)
        needed = [m for m in messages if type(m).__name__ != "Repulsion"]
        for k, message in enumerate(messages):
            assert parts.view(True, nothing) is None or k > messages.index(needed[-1]), k
            parts.add(message)
        got, want = parts.view(True, nothing), tick_view(record)
        assert got is not None
        for name in ("tick", "t", "r_k", "r_alpha", "k_d"):
            assert getattr(got, name) == getattr(want, name)
        for name in ("p", "v", "u", "sensed", "obstacle_p", "target_p"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), name


def test_log_lines_parse_and_levels() -> None:
    from swarm.trace.plottable import LOG_ERROR, LOG_INFO, LOG_WARNING, log_level, parse_log_line

    assert parse_log_line("12 agent#3 claimed robot slot 1 of 4\n") == (
        12, "agent#3", "claimed robot slot 1 of 4"
    )  # fmt: skip
    assert parse_log_line("12 world") == (12, "world", "")
    assert parse_log_line("x world hi") is None and parse_log_line("") is None
    assert log_level("error: the world left") == LOG_ERROR
    assert log_level("stopped by SIGINT") == LOG_WARNING
    assert log_level("done; no message rejected") == LOG_INFO
