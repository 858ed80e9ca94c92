"""``swarm convert``: the output read back with the ``mcap`` package; every channel has a JSON
schema and every message validates against it; nothing is lost or reordered; bad input is
one line."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import jsonschema
import msgpack
import pytest
from mcap.reader import make_reader

from swarm.config.scenario import load_scenario
from swarm.trace.writer import TraceWriter
from swarm.wire.keys import Keys
from swarm.wire.messages import End, Fault, Header, Net, Tally

SWARM = [sys.executable, "-m", "swarm.cli"]


def _swarm(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*SWARM, *args], cwd=cwd, capture_output=True, text=True, timeout=120, check=False
    )


@pytest.fixture(scope="module")
def sensing_trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """1 s of paper-fig5 in which every robot senses every obstacle (a huge r^beta): every
    data kind of a lockstep run, and the four typed channels but /log."""
    d = tmp_path_factory.mktemp("convert")
    done = _swarm(
        "simulate",
        "paper-fig5",
        "--duration",
        "1",
        "--set",
        "controller.r_beta=1e3",
        "-o",
        "fig5.mcap",
        "-q",
        cwd=d,
    )
    assert done.returncode == 0, done.stderr
    return d / "fig5.mcap"


@pytest.fixture(scope="module")
def control_trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The kinds a simulate trace lacks: end, tally, net and fault, a payload that fails
    validation, and a typed /log line."""
    path = tmp_path_factory.mktemp("convert") / "control.mcap"
    loaded = load_scenario("paper-fig5", duration=0.1)
    keys = Keys("ctl")
    h = Header(tick=3, t=0.03, sender="world", stamp_ns=5)
    with TraceWriter(path, keys, loaded, producer="test") as w:
        w.write(keys.fault("world"), Fault(h, "agent/1", "lost", 0.4, 0.0), log_ns=30)
        w.write(keys.net("world"), Net(h, ["state"], [1], [3], [0], [0.01], [0.02]), log_ns=31)
        w.write(keys.tally("world"), Tally(h, {keys.state(): 4}), log_ns=32)
        w.write(keys.end(), End(h, 4, "complete", True), log_ns=33)
        w.write_raw(keys.state(), b"\xc1 not msgpack", 5, log_ns=34)
        w.write_json(
            "/log",
            {
                "timestamp": {"sec": 0, "nsec": 1},
                "level": 2,
                "message": "hi",
                "name": "world",
                "file": "",
                "line": 0,
            },
            5,
            35,
        )
    return path


def _read(path: Path) -> tuple[dict[str, dict], list[tuple[str, int, int, int, bytes]], dict]:
    """Each topic's (message encoding, schema encoding, schema), the messages in file order
    (topic, log_time, publish_time, sequence, data) and the metadata."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = {}
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            channels[channel.topic] = {
                "encoding": channel.message_encoding,
                "schema_encoding": schema.encoding if schema else None,
                "schema": json.loads(schema.data) if schema else None,
                "metadata": dict(channel.metadata),
            }
        messages = [
            (c.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _s, c, m in reader.iter_messages(log_time_order=False)
        ]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return channels, messages, metadata


def _check_every_message(path: Path) -> Counter[str]:
    channels, messages, _ = _read(path)
    for topic, channel in channels.items():
        assert channel["encoding"] == "json", topic
        assert channel["schema_encoding"] == "jsonschema", topic
        jsonschema.validators.validator_for(channel["schema"]).check_schema(channel["schema"])
    validators = {
        t: jsonschema.validators.validator_for(c["schema"])(c["schema"])
        for t, c in channels.items()
    }
    for topic, *_times, data in messages:
        validators[topic].validate(json.loads(data))
    return Counter(topic for topic, *_ in messages)


def test_every_channel_has_a_json_schema_and_every_message_validates(
    sensing_trace: Path, tmp_path: Path
) -> None:
    done = _swarm("convert", str(sensing_trace), "-o", "out.mcap", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    counts = _check_every_message(tmp_path / "out.mcap")
    _, original, _ = _read(sensing_trace)
    assert counts == Counter(topic for topic, *_ in original)  # every message, none added
    kinds = {
        "/world/state",
        "/world/obstacles",
        "/world/sensing/0",
        "/agent/0/repulsion",
        "/coordinator/rk",
        "/agent/3/command",
        "/viz/scene",
        "/swarm/summary",
    }
    assert kinds <= set(counts)
    assert f"out.mcap: {sum(counts.values())} messages on {len(counts)} channels" in done.stdout


def test_the_json_carries_the_wire_values_and_the_times(
    sensing_trace: Path, tmp_path: Path
) -> None:
    assert _swarm("convert", str(sensing_trace), "-o", "o.mcap", cwd=tmp_path).returncode == 0
    channels, converted, metadata = _read(tmp_path / "o.mcap")
    _, original, source_metadata = _read(sensing_trace)
    assert [m[:4] for m in converted] == [m[:4] for m in original]  # times and order kept
    state_in = next(m[4] for m in original if m[0] == "/world/state")
    state_out = json.loads(next(m[4] for m in converted if m[0] == "/world/state"))
    wire = msgpack.unpackb(state_in)
    assert state_out["tick"] == wire["tick"] == 0 and state_out["stamp_ns"] == wire["stamp_ns"]
    assert state_out["p"][0] == {"x": 40.0, "y": 70.0}  # paper-fig5's first robot starts there
    assert channels["/world/state"]["metadata"]["converted_from"] == "msgpack"
    assert metadata["swarm.run"] == {**source_metadata["swarm.run"], "converted": "json"}


def test_control_kinds_and_a_bad_payload(control_trace: Path, tmp_path: Path) -> None:
    done = _swarm("convert", str(control_trace), "-o", "c.mcap", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    counts = _check_every_message(tmp_path / "c.mcap")
    assert counts == Counter(
        {"/world/fault": 1, "/world/net": 1, "/world/tally": 1, "/world/end": 1, "/log": 1}
    )
    assert "swarm convert: /world/state: 1 messages failed validation, left out" in done.stderr


def test_default_output_quiet_verbose_and_analyze_of_a_copy(
    sensing_trace: Path, tmp_path: Path
) -> None:
    copy = tmp_path / "t.mcap"
    copy.write_bytes(sensing_trace.read_bytes())
    assert _swarm("convert", "t.mcap", "-q", cwd=tmp_path).stdout == ""
    assert (tmp_path / "t.json.mcap").is_file()
    verbose = _swarm("convert", "t.mcap", "-v", cwd=tmp_path).stdout.splitlines()
    assert any(line.split()[:2] == ["/world/state", "swarm.wire.State"] for line in verbose)
    refused = _swarm("analyze", "t.json.mcap", cwd=tmp_path)
    assert refused.returncode == 2 and "a JSON copy made by swarm convert" in refused.stderr


@pytest.mark.parametrize(
    ("content", "message"),
    [(None, "no such file"), (b"hello, not an MCAP", "not a readable MCAP file")],
)
def test_bad_input_is_one_line(tmp_path: Path, content: bytes | None, message: str) -> None:
    if content is not None:
        (tmp_path / "in.mcap").write_bytes(content)
    done = _swarm("convert", "in.mcap", "-o", "out.mcap", cwd=tmp_path)
    assert done.returncode == 2 and message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out.mcap").exists()


def test_a_truncated_trace_converts_up_to_its_last_whole_record(
    sensing_trace: Path, tmp_path: Path
) -> None:
    data = sensing_trace.read_bytes()
    # cut where the data section ends (the footer's summary_start, less the 13-byte DataEnd
    # record before it): every chunk whole, no summary and no footer, as a killed writer's
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)
    (tmp_path / "cut.mcap").write_bytes(data[: summary_start - 13])
    done = _swarm("convert", "cut.mcap", "-o", "cut.json.mcap", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "truncated (no footer)" in done.stderr
    _, original, _ = _read(sensing_trace)
    assert _check_every_message(tmp_path / "cut.json.mcap") == Counter(m[0] for m in original)
