"""``swarm router``: a Zenoh router in a Python session, so a run needs no zenohd."""

from __future__ import annotations

import argparse
import signal
import sys

from swarm.cli.args import endpoints_from_args, environment
from swarm.config.errors import EXIT_INTERRUPTED
from swarm.transport.session import open_session

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def main(args: argparse.Namespace) -> int:
    net = endpoints_from_args(args, environment(), mode="router")
    if not net.listen:
        net = type(net)(net.mode, net.connect, (DEFAULT_LISTEN,), net.lowlatency)
    received: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        received.append(signum)

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)
    session = open_session(net)
    try:
        print(f"router listening on {', '.join(net.listen)}", file=sys.stderr, flush=True)
        while not received:
            signal.pause()  # returns after any handled signal
    finally:
        session.close()
    return EXIT_INTERRUPTED if received[0] == signal.SIGINT else 0
