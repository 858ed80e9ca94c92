"""A lean MCAP writer: the ``mcap`` package's file layout at a fraction of its cost per message.

Why not the ``mcap`` package's ``Writer``: it builds a ``Message`` object per message and writes
its fields one ``struct.pack`` and one seek at a time, ~6 us per message. Why not foxglove-sdk's
Rust writer (``foxglove.open_mcap``, ~1 us): its ``Channel.log(msg, log_time)`` takes no
publish time (it writes ``publish_time = log_time``) and no sequence, and its header's library
is its own, while every trace records the sender's stamp as ``publish_time`` (the latency
analysis and the sim timeline depend on it; docs/trace-format.md). So this module packs each
message record with one ``struct.pack`` into the open chunk, and uses the ``mcap`` package's
record classes for everything that is written once per chunk or per file (chunks, message
indexes, schemas, channels, metadata, attachments, the summary section and the footer).

The output has what the ``mcap`` package writes: zstd chunks (~1 MiB uncompressed) with their
CRC, a message index per channel per chunk, schemas and channels in the data section before
the chunk of their first message (outside chunks, as the spec allows) and repeated in the
summary, statistics, chunk, attachment and metadata indexes,
summary offsets and the summary CRC. The data section CRC is 0 ("not computed", as the spec
allows): computing it would cost a pass over every byte written.
"""

from __future__ import annotations

import struct
import zlib
from typing import BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
CHUNK_SIZE = 1 << 20  # uncompressed bytes per chunk, as the mcap package
# zstd level 1, not the library's 3: on this project's chunks it compresses as well (ratio
# 2.81 against 2.83 at N = 100, 4.82 against 4.61 at N = 4) in 40-60 % of the time
# (bench/bench_trace.py's compression line; docs/performance.md)
ZSTD_LEVEL = 1
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_MESSAGE_FIXED = 2 + 4 + 8 + 8


def _message_index(channel_id: int, records: list[tuple[int, int]]) -> bytes:
    """A MessageIndex record (what ``mcap.records.MessageIndex.write`` writes, 16 bytes per
    message at once instead of two calls per message)."""
    pairs = struct.pack(f"<{2 * len(records)}Q", *(x for record in records for x in record))
    return struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(pairs), channel_id,
                       len(pairs)) + pairs  # fmt: skip


def message_records(
    channel_ids: np.ndarray,
    sequences: np.ndarray,
    log_times: np.ndarray,
    publish_times: np.ndarray,
    payloads: np.ndarray,
) -> np.ndarray:
    """(B, R, 31 + L) uint8: the Message records of B ticks of R channels (``channel_ids``,
    (R,)), whose payloads are all L bytes long ((B, R, L) uint8), with (B, R) ``sequences``
    and (B,) times: each the bytes :meth:`McapWriter.add_message` writes for it."""
    b, r, size = payloads.shape
    records = np.empty((b, r, _MESSAGE.size + size), dtype=np.uint8)
    records[..., 0] = Opcode.MESSAGE
    records[..., 1:9] = np.array([_MESSAGE_FIXED + size], dtype="<u8").view(np.uint8)
    records[..., 9:11] = channel_ids.astype("<u2")[:, None].view(np.uint8)
    records[..., 11:15] = sequences.astype("<u4")[..., None].view(np.uint8)
    records[..., 15:23] = log_times.astype("<u8")[:, None, None].view(np.uint8)
    records[..., 23:31] = publish_times.astype("<u8")[:, None, None].view(np.uint8)
    records[..., _MESSAGE.size :] = payloads
    return records


class McapWriter:
    """Streams one MCAP file; ``finish`` writes the summary and the footer."""

    def __init__(
        self, stream: BinaryIO, profile: str, library: str, chunk_size: int = CHUNK_SIZE
    ) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._attachments = self._metadata = 0
        # the open chunk: its records, size, message count, times, and per channel the
        # (log_time, offset) of each message (its message index)
        self._chunk: list[bytes] = []
        self._chunk_bytes = 0
        self._chunk_messages = 0
        self._chunk_start: int | None = None
        self._chunk_end = 0
        self._index: dict[int, list[tuple[int, int]]] = {}
        # the index of what add_records wrote: (channel ids, log time, offsets) per call
        self._bulk: list[tuple[np.ndarray, int, np.ndarray]] = []
        stream.write(MAGIC)
        self._write_records(Header(profile=profile, library=library))

    # -- records written once
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas[schema.id] = schema
        self._write_records(schema)
        return schema.id

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels[channel.id] = channel
        self._counts[channel.id] = 0
        self._write_records(channel)
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._stream.tell()
        length = self._write_records(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))
        self._metadata += 1

    def add_attachment(
        self, log_time: int, create_time: int, name: str, media_type: str, data: bytes
    ) -> None:
        offset = self._stream.tell()
        attachment = Attachment(create_time=create_time, log_time=log_time, name=name,
                                media_type=media_type, data=data)  # fmt: skip
        length = self._write_records(attachment)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                create_time=create_time,
                log_time=log_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self._attachments += 1

    # -- the hot path
    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int
    ) -> None:
        offset = self._chunk_bytes
        record = _MESSAGE.pack(5, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time,
                               publish_time)  # fmt: skip
        self._chunk.append(record)
        self._chunk.append(data)
        self._chunk_bytes = offset + len(record) + len(data)
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        index.append((log_time, offset))
        self._counts[channel_id] += 1
        if self._chunk_start is None or log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        self._chunk_messages += 1
        if self._chunk_bytes >= self._chunk_size:
            self._finish_chunk()

    def add_messages(
        self,
        channel_ids: list[int],
        sequences: list[int],
        log_time: int,
        publish_time: int,
        payloads: list[bytes],
    ) -> None:
        """:meth:`add_message` of each payload in turn, all with the same times (one tick's
        messages): the same records, with the per-call work done once."""
        offset = self._chunk_bytes
        chunk, index, counts, pack = self._chunk, self._index, self._counts, _MESSAGE.pack
        for channel_id, sequence, data in zip(channel_ids, sequences, payloads, strict=True):
            size = len(data)
            chunk.append(pack(5, _MESSAGE_FIXED + size, channel_id, sequence, log_time,
                              publish_time))  # fmt: skip
            chunk.append(data)
            entries = index.get(channel_id)
            if entries is None:
                entries = index[channel_id] = []
            entries.append((log_time, offset))
            counts[channel_id] += 1
            offset += _MESSAGE.size + size
        self._chunk_bytes = offset
        self._chunk_messages += len(payloads)
        if self._chunk_start is None or log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        if offset >= self._chunk_size:
            self._finish_chunk()

    def add_records(
        self, channel_ids: np.ndarray, log_time: int, records: bytes, offsets: np.ndarray
    ) -> None:
        """Messages whose records are already built (:func:`message_records`), all logged
        at ``log_time``: ``records`` holds one per channel of ``channel_ids``, starting at
        ``offsets`` within it. Their index entries are kept as arrays and merged into the
        chunk's message indexes when it ends."""
        offset = self._chunk_bytes
        self._chunk.append(records)
        self._bulk.append((channel_ids, log_time, offsets + offset))
        self._chunk_bytes = offset + len(records)
        self._chunk_messages += len(channel_ids)
        if self._chunk_start is None or log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        if self._chunk_bytes >= self._chunk_size:
            self._finish_chunk()

    def _index_parts(self, index_start: int) -> tuple[list[bytes], dict[int, int]]:
        """The open chunk's MessageIndex records and each one's file offset, one per channel
        in the order of the channel's first message."""
        parts: list[bytes] = []
        offsets: dict[int, int] = {}
        size = 0
        if not self._bulk:
            for channel_id, records in self._index.items():
                offsets[channel_id] = index_start + size
                part = _message_index(channel_id, records)
                parts.append(part)
                size += len(part)
            return parts, offsets
        channels = [np.concatenate([ids for ids, _, _ in self._bulk])]
        logs = [np.concatenate([np.full(len(ids), log) for ids, log, _ in self._bulk])]
        places = [np.concatenate([at for _, _, at in self._bulk])]
        ids_of, counts = np.unique(channels[0], return_counts=True)
        for channel_id, count in zip(ids_of.tolist(), counts.tolist(), strict=True):
            self._counts[channel_id] += count
        for channel_id, records in self._index.items():
            pairs = np.array(records, dtype=np.int64).reshape(-1, 2)
            channels.append(np.full(len(records), channel_id))
            logs.append(pairs[:, 0])
            places.append(pairs[:, 1])
        channel, log, place = (np.concatenate(x) for x in (channels, logs, places))
        order = np.lexsort((place, channel))
        channel, log, place = channel[order], log[order], place[order]
        starts = np.flatnonzero(np.diff(channel, prepend=-1))
        ends = np.append(starts[1:], len(channel))
        for first in np.argsort(place[starts], kind="stable").tolist():
            a, z = int(starts[first]), int(ends[first])
            channel_id = int(channel[a])
            pairs = np.empty((z - a, 2), dtype="<u8")
            pairs[:, 0], pairs[:, 1] = log[a:z], place[a:z]
            body = pairs.tobytes()
            part = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(body), channel_id,
                               len(body)) + body  # fmt: skip
            offsets[channel_id] = index_start + size
            parts.append(part)
            size += len(part)
        return parts, offsets

    # -- chunks
    def flush(self) -> None:
        """Write the open chunk out now, so that a reader of the file gets it even if this
        writer is killed before :meth:`finish` (the recorder calls it every second)."""
        self._finish_chunk()
        self._stream.flush()

    def _reset_chunk(self) -> None:
        self._chunk = []
        self._chunk_bytes = 0
        self._chunk_messages = 0
        self._chunk_start = None
        self._chunk_end = 0
        self._index = {}
        self._bulk = []

    def _finish_chunk(self) -> None:
        if not self._chunk_messages:
            return
        raw = b"".join(self._chunk)
        compressed = self._compressor.compress(raw)
        start, end = self._chunk_start or 0, self._chunk_end
        chunk = Chunk(compression="zstd", data=compressed, message_start_time=start,
                      message_end_time=end, uncompressed_crc=zlib.crc32(raw),
                      uncompressed_size=len(raw))  # fmt: skip
        chunk_offset = self._stream.tell()
        chunk_length = self._write_records(chunk)
        parts, offsets = self._index_parts(self._stream.tell())
        index_bytes = b"".join(parts)
        self._stream.write(index_bytes)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=chunk_offset,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=len(index_bytes),
                compression="zstd",
                compressed_size=len(compressed),
                uncompressed_size=len(raw),
            )
        )
        self._message_count += self._chunk_messages
        self._start_time = start if self._start_time is None else min(self._start_time, start)
        self._end_time = max(self._end_time, end)
        self._reset_chunk()

    def _write_records(
        self, *records: Header | Schema | Channel | Metadata | Attachment | Chunk | DataEnd | Footer
    ) -> int:
        builder = RecordBuilder()
        for record in records:
            record.write(builder)
        data = builder.end()
        self._stream.write(data)
        return len(data)

    # -- the end
    def finish(self) -> None:
        self._finish_chunk()
        self._write_records(DataEnd(data_section_crc=0))
        summary_start = self._stream.tell()
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list[object]) -> None:
            begin = builder.count
            for record in records:
                record.write(builder)  # type: ignore[attr-defined]
            if records:
                offsets.append(SummaryOffset(group_opcode=opcode,
                                             group_start=summary_start + begin,
                                             group_length=builder.count - begin))  # fmt: skip

        statistics = Statistics(
            attachment_count=self._attachments,
            channel_count=len(self._channels),
            channel_message_counts={k: n for k, n in self._counts.items() if n},
            chunk_count=len(self._chunk_indexes),
            message_count=self._message_count,
            message_end_time=self._end_time,
            message_start_time=self._start_time or 0,
            metadata_count=self._metadata,
            schema_count=len(self._schemas),
        )
        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        group(Opcode.STATISTICS, [statistics])
        group(Opcode.CHUNK_INDEX, list(self._chunk_indexes))
        group(Opcode.ATTACHMENT_INDEX, list(self._attachment_indexes))
        group(Opcode.METADATA_INDEX, list(self._metadata_indexes))
        offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start), crc)
        self._stream.write(summary)
        self._write_records(Footer(summary_start=summary_start,
                                   summary_offset_start=offset_start, summary_crc=crc))  # fmt: skip
        self._stream.write(MAGIC)
