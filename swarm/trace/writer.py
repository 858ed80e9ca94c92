"""The run trace: one MCAP file per run, the same layout for every producer.

Layout (docs/trace-format.md):
- one channel per Zenoh key, topic = the key without its ``swarm/<run>`` prefix
  (``/world/state``: the same topics in every run), message encoding ``msgpack``, no schema,
  the key and the run id in the channel's metadata;
- ``log_time``: on the ``sim`` timeline (``swarm simulate``, lockstep runs) the tick's sim time,
  ns from the run's t = 0 (:func:`sim_ns`); on the ``receive`` timeline (realtime runs) the
  wall-clock ns when the recorder received the message (metadata key ``timeline``);
- ``publish_time``: the sender's ``stamp_ns`` (wall-clock ns at send);
- a Metadata record ``swarm.run`` with the resolved configuration;
- the scenario file and its resolved form as Attachments;
- a ``foxglove.SceneUpdate`` channel in JSON for Foxglove's 3D panel, and the typed JSON
  channels of :mod:`swarm.trace.plottable` (summary, robot poses, logs).

Writing streams through MCAP chunks (:mod:`swarm.trace.mcap_writer`, why not the ``mcap``
package's writer or foxglove-sdk's is said there), so memory stays bounded, and
:meth:`TraceWriter.close` (also on Ctrl-C, via the context manager) writes the summary so the
file is valid.
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import orjson

from swarm import __version__
from swarm.channel.model import rk_omitted
from swarm.config.scenario import LoadedScenario
from swarm.trace.mcap_writer import McapWriter
from swarm.trace.plottable import FRAMES_TOPIC, SCHEMA_OF_TOPIC, json_schema
from swarm.trace.scene import SCENE_UPDATE_JSONSCHEMA
from swarm.wire.keys import Keys
from swarm.wire.messages import SCHEMA_VERSION, Message, encode

METADATA_NAME = "swarm.run"
# A later part of a run's trace (a recorder that joined the run under way): docs/trace-format.md
PART_METADATA_NAME = "swarm.part"
MESSAGE_ENCODING = "msgpack"
SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"
FLUSH_PERIOD_S = 1.0  # the recorder writes its chunk out at least this often (docs/reliability.md)
# 2: sensing, repulsion and r_k only where docs/protocol.md sends them; 3: stable topics
# (no run id in them), the sim timeline in lockstep
TRACE_FORMAT_VERSION = 3
SIM_TIMELINE, RECEIVE_TIMELINE = "sim", "receive"


def timeline_of(mode: str) -> str:
    """What ``log_time`` is: the sim time in lockstep (each tick is a state of the world, and
    the wall clock says only how busy the machine was), the receive time in realtime."""
    return SIM_TIMELINE if mode == "lockstep" else RECEIVE_TIMELINE


def sim_ns(t: float) -> int:
    """A tick's ``log_time`` on the sim timeline: its sim time t in ns, epoch the run's t = 0."""
    return round(t * 1e9)


def run_metadata(
    keys: Keys, loaded: LoadedScenario, producer: str, extra: dict[str, str] | None = None
) -> dict[str, str]:
    scenario = loaded.scenario
    mode = (extra or {}).get("mode", "lockstep")  # the reference run is a lockstep run
    data = {
        "run_id": keys.run,
        "key_prefix": keys.prefix,
        "producer": producer,
        "trace_format": str(TRACE_FORMAT_VERSION),
        "schema_version": str(SCHEMA_VERSION),
        "swarm_version": __version__,
        "scenario": scenario.meta.name,
        "scenario_source": loaded.source,
        "robots": str(scenario.n_robots),
        "obstacles": str(len(scenario.obstacles)),
        "dt": repr(scenario.sim.dt),
        "config": json.dumps(scenario.model_dump(mode="json"), sort_keys=True),
        # "true": a tick with no rk message and an empty State.sensed has the r_k of eq. 19
        # with an empty sum (swarm.sim.tracing.rk_omitted); readers fill it in
        "implied_rk": json.dumps(rk_omitted(mode, scenario)),
        "timeline": timeline_of(mode),
    }
    data.update(extra or {})
    return data


class LiveSink(Protocol):
    """Where the typed JSON messages also go as they are written (``swarm.trace.live``)."""

    def publish(self, topic: str, payload: bytes, log_ns: int) -> None: ...


class TraceWriter:
    """Streams messages into an MCAP file; channels are registered on first use. With
    ``live``, every typed JSON message (scene, summary, poses, logs) is also published."""

    def __init__(
        self,
        path: str | Path,
        keys: Keys,
        loaded: LoadedScenario,
        producer: str,
        extra_metadata: dict[str, str] | None = None,
        live: LiveSink | None = None,
    ) -> None:
        self.path = Path(path)
        self.live = live
        self.keys = keys
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("wb")
        self._writer = McapWriter(self._file, profile="", library=f"swarm-formation/{__version__}")
        self._channels: dict[str, int] = {}
        self._json_channels: dict[str, int] = {}
        self._json_sequence: dict[str, int] = {}
        self.json_counts: dict[str, int] = {}  # messages per typed JSON topic
        self._sequence: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._scene_schema = self._writer.register_schema(
            name=SCENE_SCHEMA_NAME, encoding="jsonschema", data=_scene_jsonschema()
        )
        self._closed = False
        self._flush_due = time.monotonic() + FLUSH_PERIOD_S
        now = time.time_ns()
        self._writer.add_metadata(
            METADATA_NAME, run_metadata(keys, loaded, producer, extra_metadata)
        )
        self._writer.add_attachment(
            now, now, "scenario.toml", "application/toml", loaded.text.encode("utf-8")
        )
        resolved = json.dumps(loaded.scenario.model_dump(mode="json"), indent=2).encode()
        self._writer.add_attachment(
            now, now, "scenario.resolved.json", "application/json", resolved
        )

    def _channel(self, key: str) -> int:
        channel = self._channels.get(key)
        if channel is None:
            topic = self.keys.topic(key)
            about = {"key": key, "run_id": self.keys.run, "key_prefix": self.keys.prefix}
            if key == self.keys.scene():
                channel = self._writer.register_channel(topic, "json", self._scene_schema, about)
            else:
                about["kind"] = self.keys.kind_of(key) or "unknown"
                channel = self._writer.register_channel(topic, MESSAGE_ENCODING, 0, about)
            self._channels[key] = channel
            self._sequence[key] = 0
            self.counts[key] = 0
        return channel

    def write_raw(
        self, key: str, payload: bytes, publish_ns: int, log_ns: int | None = None
    ) -> None:
        """Write an already-encoded payload (the recorder's path: bytes as received)."""
        channel = self._channel(key)
        sequence = self._sequence[key] = self._sequence[key] + 1
        self.counts[key] += 1
        self._writer.add_message(
            channel,
            log_time=time.time_ns() if log_ns is None else log_ns,
            data=payload,
            publish_time=publish_ns,
            sequence=sequence,
        )

    def write_raws(
        self, keys: list[str], payloads: list[bytes], publish_ns: int, log_ns: int
    ) -> None:
        """:meth:`write_raw` of each (key, payload) in turn, all with the same times."""
        channels, sequences = [], []
        sequence_of, counts = self._sequence, self.counts
        for key in keys:
            channels.append(self._channel(key))
            sequence = sequence_of[key] = sequence_of[key] + 1
            sequences.append(sequence)
            counts[key] += 1
        self._writer.add_messages(channels, sequences, log_ns, publish_ns, payloads)

    def reserve(self, keys: list[str], ticks: int) -> tuple[np.ndarray, np.ndarray]:
        """The channel ids of ``keys`` (R,) and the (ticks, R) sequences of their next
        ``ticks`` messages each, counted as written: for :meth:`write_records`."""
        channels = np.array([self._channel(key) for key in keys], dtype=np.int64)
        first = np.array([self._sequence[key] for key in keys], dtype=np.int64)
        for key in keys:
            self._sequence[key] += ticks
            self.counts[key] += ticks
        return channels, first + np.arange(1, ticks + 1)[:, None]

    def write_records(
        self, channels: np.ndarray, log_ns: int, records: bytes, offsets: np.ndarray
    ) -> None:
        """Messages already built as MCAP records (``mcap_writer.message_records``) on
        channels of :meth:`reserve`, starting at ``offsets`` in ``records``."""
        self._writer.add_records(channels, log_ns, records, offsets)

    def write(self, key: str, message: Message, log_ns: int | None = None) -> None:
        self.write_raw(key, encode(message), message.header.stamp_ns, log_ns)

    def write_scene(
        self,
        scene: dict[str, Any],
        publish_ns: int,
        log_ns: int | None = None,
        frames: dict[str, Any] | None = None,
    ) -> None:
        """One scene, and with it the frames the 3D view can follow (``/tf``,
        ``swarm.trace.plottable.frame_transforms``), at the same times."""
        payload = orjson.dumps(scene, option=orjson.OPT_SERIALIZE_NUMPY)
        log_ns = time.time_ns() if log_ns is None else log_ns
        self.write_raw(self.keys.scene(), payload, publish_ns, log_ns)
        if self.live is not None:
            self.live.publish(self.keys.topic(self.keys.scene()), payload, log_ns)
        if frames is not None:
            self.write_json(FRAMES_TOPIC, frames, publish_ns, log_ns)

    def write_json(
        self, topic: str, message: dict[str, Any], publish_ns: int, log_ns: int | None = None
    ) -> None:
        """One message of a typed JSON channel (``swarm.trace.plottable.SCHEMA_OF_TOPIC``)."""
        data = orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)
        self.write_json_bytes(topic, data, publish_ns, log_ns)

    def write_json_bytes(
        self, topic: str, data: bytes, publish_ns: int, log_ns: int | None = None
    ) -> None:
        """:meth:`write_json` of a message already serialised (what ``orjson.dumps`` of it
        returns)."""
        channel = self._json_channels.get(topic)
        if channel is None:
            name = SCHEMA_OF_TOPIC[topic]
            schema = self._writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(json_schema(name)).encode()
            )
            about = {"run_id": self.keys.run, "key_prefix": self.keys.prefix}
            channel = self._writer.register_channel(topic, "json", schema, about)
            self._json_channels[topic] = channel
            self._json_sequence[topic] = 0
            self.json_counts[topic] = 0
        sequence = self._json_sequence[topic] = self._json_sequence[topic] + 1
        self.json_counts[topic] += 1
        log_ns = time.time_ns() if log_ns is None else log_ns
        self._writer.add_message(
            channel, log_time=log_ns, data=data, publish_time=publish_ns, sequence=sequence
        )
        if self.live is not None:
            self.live.publish(topic, data, log_ns)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record now (the run's own ``swarm.run`` is written at the start)."""
        self._writer.add_metadata(name, data)

    def flush_if_due(self, period_s: float = FLUSH_PERIOD_S) -> None:
        """End the chunk in progress and write it out if ``period_s`` has passed since the
        last time: a writer killed with -9 leaves a file readable up to then."""
        now = time.monotonic()
        if now >= self._flush_due:
            self._flush_due = now + period_s
            self._writer.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._writer.finish()
            except OSError:
                pass  # a full disk: the file holds what was flushed (swarm analyze reads it)
            finally:
                with contextlib.suppress(OSError):
                    self._file.close()

    def __enter__(self) -> TraceWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _scene_jsonschema() -> bytes:
    return json.dumps(SCENE_UPDATE_JSONSCHEMA).encode()


def network_metadata(loaded: LoadedScenario) -> dict[str, str]:
    """The channel model in the trace's ``swarm.run`` record, so analysis can tell runs apart
    without parsing the whole config. The neighbour channel's rules appear once set."""
    network = loaded.scenario.network
    return {
        "network": json.dumps(network.model_dump(mode="json", exclude_none=True), sort_keys=True),
        "network_seed": str(network.seed),
    }
