"""The lean MCAP writer (swarm.trace.mcap_writer) against the ``mcap`` package's readers: the
indexed reader (summary, chunk and message indexes) and the linear stream reader with CRCs."""

from __future__ import annotations

import io

from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import SeekingReader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from swarm.trace.mcap_writer import McapWriter

messages = st.lists(
    st.tuples(st.integers(0, 2), st.integers(0, 2**40), st.binary(max_size=300)), max_size=80
)


@settings(max_examples=40, deadline=None)
@given(messages, st.integers(64, 4096))
def test_what_is_written_is_read_back_by_the_mcap_package(
    written: list[tuple[int, int, bytes]], chunk_size: int
) -> None:
    buffer = io.BytesIO()
    writer = McapWriter(buffer, profile="", library="test", chunk_size=chunk_size)
    schema = writer.register_schema("s", "jsonschema", b"{}")
    channels = [writer.register_channel(f"/c{k}", "json", schema, {"k": str(k)}) for k in range(3)]
    writer.add_metadata("swarm.run", {"a": "b"})
    writer.add_attachment(1, 2, "x.txt", "text/plain", b"hello")
    for sequence, (k, log_time, data) in enumerate(written):
        writer.add_message(channels[k], log_time, data, log_time + 7, sequence)
    writer.finish()
    raw = buffer.getvalue()

    reader = SeekingReader(io.BytesIO(raw), validate_crcs=True)
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(written)
    assert [c.topic for c in summary.channels.values()] == ["/c0", "/c1", "/c2"]
    got = [(ch.id, m.log_time, m.data, m.publish_time, m.sequence)
           for _, ch, m in reader.iter_messages(log_time_order=False)]  # fmt: skip
    want = [(channels[k], t, d, t + 7, i) for i, (k, t, d) in enumerate(written)]
    assert got == want
    assert sorted(m.log_time for _, _, m in reader.iter_messages(topics=["/c1"])) == sorted(
        t for k, t, _ in written if k == 1
    )
    assert [a.data for a in reader.iter_attachments()] == [b"hello"]
    assert [m.metadata for m in reader.iter_metadata()] == [{"a": "b"}]
    # every record, CRCs checked, without the indexes
    linear = [r for r in StreamReader(io.BytesIO(raw), validate_crcs=True).records]
    assert [(r.channel_id, r.log_time) for r in linear if isinstance(r, Message)] == [
        (channels[k], t) for k, t, _ in written
    ]
