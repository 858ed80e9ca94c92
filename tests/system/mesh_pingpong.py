"""Round trips through the router mesh (tests/system/test_router_mesh.py).

    python mesh_pingpong.py pong --connect ENDPOINT
    python mesh_pingpong.py ping --connect ENDPOINT [--count N] [--warmup N]

``pong`` echoes every ``mesh/ping`` sample on ``mesh/pong`` and declares the token
``mesh/alive/pong`` once it listens; ``ping`` waits for that token, then sends one sample at a
time and prints the round trips as JSON (microseconds, sorted). Sessions are opened exactly as
the nodes open theirs (swarm.transport.session.open_session: client, one app worker, no
scouting), with the nodes' QoS (reliable, blocking).
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
import time

import zenoh

from swarm.transport.endpoints import Endpoints
from swarm.transport.session import open_session

QOS = {
    "congestion_control": zenoh.CongestionControl.BLOCK,
    "reliability": zenoh.Reliability.RELIABLE,
}


def pong(session: zenoh.Session) -> None:
    publisher = session.declare_publisher("mesh/pong", **QOS)
    keep = [
        session.declare_subscriber("mesh/ping", lambda sample: publisher.put(sample.payload)),
        session.liveliness().declare_token("mesh/alive/pong"),
    ]
    print("pong ready", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    stop.wait()
    del keep


def ping(session: zenoh.Session, count: int, warmup: int) -> None:
    ready = threading.Event()
    alive = session.liveliness().declare_subscriber(
        "mesh/alive/pong", lambda _s: ready.set(), history=True
    )
    if not ready.wait(30):
        raise SystemExit("no pong within 30 s")
    back = threading.Event()
    echo = session.declare_subscriber("mesh/pong", lambda _s: back.set())
    publisher = session.declare_publisher("mesh/ping", **QOS)
    rtts = []
    for i in range(warmup + count):
        back.clear()
        start = time.perf_counter_ns()
        publisher.put(b"x" * 64)
        if not back.wait(5):
            raise SystemExit(f"round trip {i} lost")
        if i >= warmup:
            rtts.append((time.perf_counter_ns() - start) / 1000)
    print(json.dumps(sorted(rtts)), flush=True)
    del alive, echo


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("role", choices=("ping", "pong"))
    parser.add_argument("--connect", required=True)
    parser.add_argument("--count", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=200)
    args = parser.parse_args()
    session = open_session(Endpoints("client", (args.connect,), (), connect_timeout=30.0))
    try:
        if args.role == "pong":
            pong(session)
        else:
            ping(session, args.count, args.warmup)
    finally:
        session.close()


if __name__ == "__main__":
    main()
