"""The codec of the control payloads: the config and slot queries and their replies.

Data messages have their typed codec in :mod:`swarm.wire.messages`; a control payload is a
msgpack map with a version, small and rare, so it stays a plain dict (docs/protocol.md).
"""

from __future__ import annotations

from typing import Any, cast

import msgpack

from swarm.wire.messages import ProtocolError

CONTROL_VERSION = 1  # version of the config/slot query payloads (docs/protocol.md)


def pack(body: dict[str, Any]) -> bytes:
    return cast(bytes, msgpack.packb({"ver": CONTROL_VERSION, **body}, use_bin_type=True))


def unpack(payload: bytes) -> dict[str, Any]:
    """A control payload (config, slot claim); raises ProtocolError."""
    try:
        body = msgpack.unpackb(payload, raw=False) if payload else {"ver": CONTROL_VERSION}
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise ProtocolError(f"not msgpack: {exc.__class__.__name__}") from None
    if not isinstance(body, dict) or body.get("ver") != CONTROL_VERSION:
        raise ProtocolError(f"expected a map with ver={CONTROL_VERSION}")
    return body
