"""A node command's ``-v`` (docs/cli.md, "Output"): its Zenoh session at the start, and the
messages it sent and received per key at the end; ``-q`` is :func:`swarm.cli.verbosity.
errors_only`."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from swarm.transport.endpoints import Endpoints
from swarm.transport.runtime import Counters, Runtime, log
from swarm.wire.keys import Keys


def session_line(net: Endpoints, keys: Keys | None) -> str:
    """A node's Zenoh session, as ``-v`` shows it at the start."""
    connect = ", ".join(net.connect) or "-"
    listen = ", ".join(net.listen) or "-"
    profile = f"secure ({net.secure})" if net.secure else "plain"
    run = f"run {keys.run} (keys {keys.prefix}/**); " if keys is not None else ""
    return (
        f"session: {run}{net.mode}, connect {connect}, listen {listen}, "
        f"{'lowlatency' if net.lowlatency else 'default'} transport, {profile}"
    )


def count_lines(counters: Counters) -> list[str]:
    """The messages a node sent and received per key, as ``-v`` shows them at the end."""
    out = [f"sent {n:>8} on {key}" for key, n in sorted(counters.sent.items())]
    out += [f"received {n:>8} on {key}" for key, n in sorted(counters.received.items())]
    return out or ["sent and received no message"]


@contextmanager
def node_session(verbose: bool, rt: Runtime, net: Endpoints) -> Iterator[None]:
    """With ``verbose``, the session line now and the message counts at the end, whatever
    way the node ends (under its member name then: an agent's is its claimed slot's)."""
    if verbose:
        log(rt.member, session_line(net, rt.keys))
    try:
        yield
    finally:
        if verbose:
            for line in count_lines(rt.counters):
                log(rt.member, line)
