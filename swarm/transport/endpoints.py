"""Where a node's Zenoh session connects and listens (no Zenoh import: the CLI reads it)."""

from __future__ import annotations

from dataclasses import dataclass

ENV_CONNECT = "SWARM_CONNECT"
ENV_LISTEN = "SWARM_LISTEN"
ENV_RUN = "SWARM_RUN"
ENV_LOWLATENCY = "SWARM_LOWLATENCY"
ENV_SECURE_DIR = "SWARM_SECURE_DIR"  # the secure profile's certificates (docs/security.md)
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
ENV_ROUTER_TIMEOUT = "SWARM_ROUTER_TIMEOUT"
CONNECT_TIMEOUT_S = 5.0  # a node's own limit for reaching its router (at most --start-timeout)
ROUTER_TIMEOUT_S = 30.0  # how long a running node waits for a lost router to come back


@dataclass(frozen=True)
class Endpoints:
    """Where a session connects and listens; read from flags, then the environment."""

    mode: str = "client"  # "client" for nodes, "router" for `swarm router`
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    lowlatency: bool = False
    # how long a client tries to reach its router (the router is listening before `swarm run`
    # starts a node; waiting out --start-timeout for an unreachable one took 60 s, issue 14)
    connect_timeout: float = CONNECT_TIMEOUT_S
    # how long a client whose router went away mid-run waits for it (the launcher restarts
    # it) before it fails with one line; --router-timeout
    router_timeout: float = ROUTER_TIMEOUT_S
    # The secure profile (docs/security.md): the certificate directory, and the member whose
    # certificate this session presents (world, coordinator, recorder, router, agent/<i>).
    secure: str | None = None
    identity: str = ""
