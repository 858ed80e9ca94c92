"""``swarm convert``: a trace with every wire channel re-encoded as JSON with a JSON Schema
(``swarm.trace.wire_json``), so Foxglove plots each one; the typed JSON channels, the
metadata and the attachments are copied as they are, with each message's log time, publish
time and sequence.

Each msgpack payload goes through :func:`swarm.wire.messages.decode` (the one validation
layer), so the JSON holds what a node would have accepted; a payload that fails it, or a
channel of no known kind, is left out and counted in :class:`Converted`.
"""

from __future__ import annotations

import json
import struct
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import orjson
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Attachment, Channel, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from swarm import __version__
from swarm.config.errors import UserError
from swarm.trace.mcap_writer import McapWriter
from swarm.trace.wire_json import schema_name, to_json, wire_schema
from swarm.trace.writer import METADATA_NAME
from swarm.wire.keys import topic_kind
from swarm.wire.messages import KINDS, ProtocolError, decode

CONVERTED_KEY = "converted"  # in the copy's swarm.run metadata: "json", made by swarm convert


@dataclass
class Converted:
    """What a conversion wrote and left out."""

    messages: int = 0  # written, all channels
    reencoded: int = 0  # of them, wire messages re-encoded as JSON
    channels: int = 0
    per_topic: Counter[str] = field(default_factory=Counter)  # messages written per topic
    schema_of: dict[str, str] = field(default_factory=dict)  # topic -> its schema's name
    invalid: Counter[str] = field(default_factory=Counter)  # topic -> payloads decode refused
    unknown: Counter[str] = field(default_factory=Counter)  # topic -> messages of no known kind
    truncated: bool = False  # the input ends before its footer: converted up to its last record
    swarm: bool = False  # the input has the swarm.run metadata record


class _Converter:
    """Copies records from a StreamReader to a McapWriter, channel by channel."""

    def __init__(self, out: McapWriter) -> None:
        self.out = out
        self.result = Converted()
        self._schemas: dict[int, Schema] = {}
        self._wire_schema: dict[str, int] = {}  # kind -> schema id in the output
        self._copied_schema: dict[int, int] = {}  # input schema id -> output schema id
        self._channel: dict[int, tuple[int, str | None, str]] = {}  # id -> (out id, kind, topic)
        self._names: dict[int, str] = {}  # output schema id -> name

    def schema(self, record: Schema) -> None:
        self._schemas[record.id] = record

    def channel(self, record: Channel) -> None:
        _run, kind = topic_kind(record.topic)
        metadata = dict(record.metadata)
        if record.message_encoding == "msgpack":
            kind = metadata.get("kind", kind)
            if kind not in KINDS:
                self._channel[record.id] = (0, None, record.topic)  # no schema: left out
                return
            schema = self._wire_schema.get(kind)
            if schema is None:
                data = json.dumps(wire_schema(kind)).encode()
                schema = self.out.register_schema(schema_name(kind), "jsonschema", data)
                self._wire_schema[kind] = schema
                self._names[schema] = schema_name(kind)
            metadata["converted_from"] = "msgpack"
        else:  # a typed JSON channel: copied with its own schema
            kind = None
            schema = self._copy_schema(record.schema_id)
        out_id = self.out.register_channel(record.topic, "json", schema, metadata)
        self._channel[record.id] = (out_id, kind, record.topic)
        self.result.channels += 1
        self.result.schema_of[record.topic] = self._names.get(schema, "(none)")

    def _copy_schema(self, schema_id: int) -> int:
        if schema_id == 0:
            return 0
        copied = self._copied_schema.get(schema_id)
        if copied is None:
            source = self._schemas[schema_id]
            copied = self.out.register_schema(source.name, source.encoding, source.data)
            self._copied_schema[schema_id] = copied
            self._names[copied] = source.name
        return copied

    def message(self, record: Message) -> None:
        out_id, kind, topic = self._channel[record.channel_id]
        if out_id == 0:
            self.result.unknown[topic] += 1
            return
        data = record.data
        if kind is not None:
            try:
                data = orjson.dumps(to_json(decode(kind, record.data)))
            except ProtocolError:
                self.result.invalid[topic] += 1
                return
            self.result.reencoded += 1
        self.out.add_message(out_id, record.log_time, data, record.publish_time, record.sequence)
        self.result.messages += 1
        self.result.per_topic[topic] += 1

    def metadata(self, record: Metadata) -> None:
        data = dict(record.metadata)
        if record.name == METADATA_NAME:
            data[CONVERTED_KEY] = "json"
            self.result.swarm = True
        self.out.add_metadata(record.name, data)

    def attachment(self, record: Attachment) -> None:
        self.out.add_attachment(
            record.log_time, record.create_time, record.name, record.media_type, record.data
        )


def _copy(source: BinaryIO, converter: _Converter) -> None:
    """Every record the converter copies, in file order (chunks opened by the reader), up to
    the end of the data section (the summary after it repeats the schemas and channels)."""
    for record in StreamReader(source).records:
        if isinstance(record, DataEnd):
            return
        if isinstance(record, Message):
            converter.message(record)
        elif isinstance(record, Channel):
            converter.channel(record)
        elif isinstance(record, Schema):
            converter.schema(record)
        elif isinstance(record, Metadata):
            converter.metadata(record)
        elif isinstance(record, Attachment):
            converter.attachment(record)


def convert(source: Path, target: Path) -> Converted:
    """Write ``target``: ``source`` with every wire channel as JSON; UserError on bad input."""
    if source.resolve() == target.resolve():
        raise UserError(f"{target}: the output would overwrite the trace it converts")
    try:
        f = source.open("rb")
    except OSError as exc:
        raise UserError(f"{source}: {exc.strerror or exc}") from None
    target.parent.mkdir(parents=True, exist_ok=True)
    with f, target.open("wb") as out_file:
        out = McapWriter(out_file, profile="", library=f"swarm-formation/{__version__}")
        converter = _Converter(out)
        problem: str | None = None
        try:
            _copy(f, converter)
        except EndOfFile:
            converter.result.truncated = True  # a cut file: what came before is written
        except (McapError, struct.error, ValueError, EOFError) as exc:
            problem = f"{type(exc).__name__}: {exc}".splitlines()[0][:120]
        except Exception as exc:  # zstandard's and lz4's errors share no base class
            if type(exc).__module__.split(".")[0] not in {"zstandard", "lz4", "_lz4"}:
                raise
            problem = f"corrupt chunk ({type(exc).__name__})"
        out.finish()
    if problem is not None:
        target.unlink(missing_ok=True)
        raise UserError(f"{source}: not a readable MCAP file ({problem})")
    if not converter.result.swarm:
        target.unlink(missing_ok=True)
        raise UserError(f"{source}: not a swarm trace (no {METADATA_NAME!r} metadata record)")
    return converter.result
