"""A Zenoh session opened for an :class:`~swarm.transport.endpoints.Endpoints`: its config,
the process's Zenoh thread settings, and a one-line error when it cannot open."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from typing import Any

import zenoh

from swarm.config.errors import UserError
from swarm.transport.endpoints import Endpoints
from swarm.transport.security import tls_config

RETRY_INIT_MS = 100  # a client's first wait before it tries its lost router again
RETRY_MAX_MS = 500  # and its longest


def zenoh_config(net: Endpoints, access_control: Mapping[str, Any] | None = None) -> zenoh.Config:
    """The session's config; with ``net.secure``, on mutual TLS with ``net.identity``'s
    certificate (checked first: a bad file raises CertificateError), and a router's
    ``access_control`` (docs/security.md)."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(net.mode))
    # Explicit endpoints only: multicast scouting would join strangers' runs on the LAN.
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps(list(net.connect)))
    config.insert_json5("listen/endpoints", json.dumps(list(net.listen)))
    # Zenoh sends a payload of 3 KiB or more through shared memory when both ends share a
    # host, such as the 100-robot state: every process then runs a watchdog thread, and at
    # N = 100 the run measured 13-15 % faster without it (docs/performance.md). Across
    # hosts it is never used.
    config.insert_json5("transport/shared_memory/enabled", "false")
    if net.lowlatency:
        # Measured on loopback: 174 us round trip through a router instead of 317 us.
        config.insert_json5("transport/unicast/lowlatency", "true")
        config.insert_json5("transport/unicast/qos/enabled", "false")
    if net.mode == "client":
        # A client that cannot reach its router fails fast with a clear message.
        config.insert_json5("connect/timeout_ms", str(int(net.connect_timeout * 1000)))
        # A client whose router goes away keeps its session and reconnects by itself to the
        # same endpoint, redeclaring its subscribers and tokens; Zenoh's default retry waits
        # 1 s, doubling to 4 s, between tries: 0.1 s to 0.5 s brings a restarted router's
        # clients back within half a second of its listening (docs/protocol.md, "Router").
        config.insert_json5(
            "connect/retry",
            json.dumps(
                {
                    "period_init_ms": RETRY_INIT_MS,
                    "period_max_ms": RETRY_MAX_MS,
                    "period_increase_factor": 2,
                }
            ),
        )
    if net.secure is not None:
        tls_config(config, net.secure, net.identity)  # tcp/ endpoints become tls/
    if access_control is not None:
        config.insert_json5("access_control", json.dumps(access_control))
    return config


# Zenoh's runtimes (rx, tx, acceptor, net, app) each start their own worker threads, and on
# loopback a message crosses several of them before it reaches Python. Handing rx, acc and net
# to the app runtime cut the round trip through the router from ~416 to ~255 us and a node's
# CPU per received message from ~100 to ~60 us here (docs/performance.md). Read by zenoh when
# the first session of the process opens; a ZENOH_RUNTIME set by the user wins. (Two app
# workers measured slower at N = 100.)
#
# The tx runtime keeps its own thread: it drains the link's queue, and the app thread runs the
# node's handlers, which publish. With tx handed to the app thread too, a put that found the
# queue full (a loaded router reading slowly) waited for the one thread that could empty it,
# and that thread was blocked in Python (on the node's lock, held by the put's caller, or in
# the put itself): nothing went out, not even keep-alives, until Zenoh closed the link 5 s
# later (wait_before_close) and the node "lost" a router that ran all along (issue 29,
# docs/reliability.md "Why a loaded machine lost its router").
ENV_ZENOH_RUNTIME = "ZENOH_RUNTIME"
ENV_RUST_LOG = "RUST_LOG"  # Zenoh's log filter, e.g. RUST_LOG=warn
ZENOH_RUNTIME = (
    "(rx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 1))"
)


# The router keeps Zenoh's own rx/tx pools: with everything handed to one app thread, a
# forwarded BLOCK message waiting for room in a link's tx queue (full with the fragments of a
# 1-10 MB put) blocked the one thread that drains that queue, and the run wedged until Zenoh
# closed the link (issue 14; tests/system/test_hostile.py). Two app workers as well.
ROUTER_ZENOH_RUNTIME = "(app: (worker_threads: 2))"


def use_zenoh_runtime(mode: str = "client") -> None:
    """This process's Zenoh thread settings, unless the environment gives its own; call it
    before the first ``zenoh.open``."""
    os.environ.setdefault(
        ENV_ZENOH_RUNTIME, ROUTER_ZENOH_RUNTIME if mode == "router" else ZENOH_RUNTIME
    )


def open_session(net: Endpoints, access_control: Mapping[str, Any] | None = None) -> zenoh.Session:
    use_zenoh_runtime(net.mode)
    if os.environ.get(ENV_RUST_LOG) and net.mode == "client":
        # Zenoh's own log, on the node's stderr, only when asked for: it says why a link
        # closed ("Unable to push non droppable network message ... Closing transport!").
        zenoh.init_log_from_env_or("error")
    try:
        config = zenoh_config(net, access_control)
    except ValueError as exc:  # CertificateError: one line naming the file, before connecting
        raise UserError(f"--secure: {exc}") from None
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = ", ".join(net.connect or net.listen) or "(no endpoint)"
        # A refused TLS handshake looks like a timeout here; the router logs the cause.
        hint = (
            f" (secure profile: is {net.secure}/ca.pem the router's CA? the router logs why)"
            if net.secure is not None and net.mode == "client"
            else " (no router there, or one on the secure profile: then pass --secure DIR)"
            if net.mode == "client"
            else ""
        )
        raise UserError(
            f"cannot open a Zenoh session ({net.mode}) at {where}: {exc}{hint}"
        ) from None
