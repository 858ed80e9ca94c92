"""The live view: the trace's typed JSON channels served over the Foxglove WebSocket protocol
(foxglove-sdk's server, subprotocol ``foxglove.websocket.v1``), to open in Foxglove with
"Open connection" -> ``ws://HOST:PORT``.

It serves what the trace writer writes as JSON (``/viz/scene``, ``/swarm/summary``,
``/viz/robots``, ``/log``; the same bytes, the same ``log_time``), never the msgpack wire
channels. It never blocks the tick: a message is encoded once for the file and handed to the
server only if a viewer has subscribed to its topic (``has_sinks``); the server queues at most
:data:`BACKLOG` messages per viewer and drops the oldest beyond that, so a slow viewer loses
frames, not the swarm ticks.
"""

from __future__ import annotations

import foxglove

from swarm.config.errors import UserError
from swarm.trace.plottable import SCHEMA_OF_TOPIC, json_schema

BACKLOG = 256  # messages queued per viewer before the oldest are dropped
SCENE_TOPIC = "/viz/scene"
LIVE_SCHEMAS = {SCENE_TOPIC: "foxglove.SceneUpdate", **SCHEMA_OF_TOPIC}


class LiveView:
    """A Foxglove WebSocket server with one channel per typed topic; ``close`` stops it."""

    def __init__(self, host: str, port: int, name: str = "swarm") -> None:
        self.host = host
        # kept: a channel stops being advertised once its Context is garbage collected
        self._context = context = foxglove.Context()
        self._channels = {
            topic: foxglove.Channel(topic, schema=json_schema(schema), context=context)
            for topic, schema in LIVE_SCHEMAS.items()
        }
        try:
            self._server = foxglove.start_server(
                name=name, host=host, port=port, context=context, message_backlog_size=BACKLOG
            )
        except Exception as exc:  # foxglove-sdk raises its own error types for a bind failure
            raise UserError(f"--live {host}:{port}: cannot serve ({exc})") from None
        self.port = self._server.port

    def publish(self, topic: str, payload: bytes, log_ns: int) -> None:
        """Hand one encoded message to the viewers subscribed to ``topic``, if any."""
        channel = self._channels.get(topic)
        if channel is not None and channel.has_sinks():
            channel.log(payload, log_time=log_ns)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def close(self) -> None:
        self._server.stop()
