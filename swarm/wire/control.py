"""The codec of the control payloads: the config and slot queries and their replies.

Data messages have their typed codec in :mod:`swarm.wire.messages`; a control payload is a
msgpack map with a version, small and rare, so it stays a plain dict (docs/protocol.md).
"""

from __future__ import annotations

from typing import Any, cast

import msgpack

from swarm.wire.messages import ProtocolError

CONTROL_VERSION = 1  # version of the config/slot query payloads (docs/protocol.md)
# The world's refusal of a slot claim in a started run with no slot free (a restarted agent
# asks again until the world has seen its old self go).
NO_FREE_SLOT = "the run has started; no robot slot is free"
# The world process's progress line on stdout (``--progress-lines``), for the launcher's bar.
PROGRESS_TAG = "@progress"


def progress_line(tick: int, t: float) -> str:
    return f"{PROGRESS_TAG} {tick} {t:.6f}"


def parse_progress(line: str) -> tuple[int, float] | None:
    """(tick, t) of a progress line, or None for any other line."""
    parts = line.split()
    if len(parts) != 3 or parts[0] != PROGRESS_TAG:
        return None
    try:
        return int(parts[1]), float(parts[2])
    except ValueError:
        return None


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
