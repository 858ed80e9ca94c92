"""The one node runtime: Zenoh config, session, keys, codec, clock, membership and shutdown.

Every node (world, agent, coordinator, recorder) is a single thread of typed handlers; this
module wires them to Zenoh so that no node repeats a loop, a codec or a signal handler.

Receive path: each subscription is a callback that runs on Zenoh's own network thread
(``indirect=False``, so no extra Python thread per subscriber). Once the node's loop
(:func:`drive`) runs, that callback decodes the sample with :func:`swarm.wire.messages.decode` (the
one validation layer), checks that the key's owner sent it and runs the node's handler right
there, publishing its outputs from the same thread: one thread wake-up per message instead of
three (docs/performance.md). A bad message is counted per reason and dropped, never raised.
Liveliness changes, queries, signals, timers and messages held by the channel model go through
one queue to the main thread. Both threads run node logic only under the runtime's one lock,
so node logic never runs concurrently with itself.

Publishing is reliable with ``CongestionControl.BLOCK`` (lockstep must not lose a message).
The transport is Zenoh's default batched one; ``--lowlatency`` (on every node of a run, router
included) selects the low-latency transport, see docs/protocol.md for the measurements.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import heapq
import json
import os
import queue
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import msgpack
import zenoh

from swarm.config.errors import UserError
from swarm.config.scenario import LoadedScenario, Scenario, ScenarioError, validate_scenario
from swarm.wire.keys import Keys, valid_run_id
from swarm.wire.messages import Message, ProtocolError, Tally, decode, encode

ENV_CONNECT = "SWARM_CONNECT"
ENV_LISTEN = "SWARM_LISTEN"
ENV_RUN = "SWARM_RUN"
ENV_LOWLATENCY = "SWARM_LOWLATENCY"
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
CONTROL_VERSION = 1  # version of the config/slot query payloads (docs/protocol.md)
POLL_S = 0.5  # longest a node blocks before it re-checks its deadlines
ZENOH_TIMEOUT = "Timeout"  # the error payload zenoh-python 1.x yields for a query that timed out


# -- configuration ------------------------------------------------------------------------


@dataclass(frozen=True)
class Net:
    """Where a session connects and listens; read from flags, then the environment."""

    mode: str = "client"  # "client" for nodes, "router" for `swarm router`
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    lowlatency: bool = False
    # how long a client tries to reach its router; the nodes started by `swarm run` use their
    # --start-timeout, since 100 interpreters starting on 2 cores can take longer than 5 s
    connect_timeout: float = 5.0


def add_net_arguments(parser: argparse.ArgumentParser, *, run: bool = True) -> None:
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"router endpoint, e.g. tcp/HOST:7447 (env {ENV_CONNECT}, comma-separated; "
        f"default {DEFAULT_ROUTER}); repeatable",
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on (env {ENV_LISTEN}); repeatable",
    )
    parser.add_argument(
        "--lowlatency",
        action="store_true",
        help="Zenoh's low-latency transport; every node of a run must agree "
        f"(env {ENV_LOWLATENCY}=1)",
    )
    if run:
        parser.add_argument("--run", metavar="RUN_ID", help=f"run id (env {ENV_RUN})")


def _split(value: str | None) -> tuple[str, ...]:
    return tuple(part.strip() for part in (value or "").split(",") if part.strip())


def net_from_args(args: argparse.Namespace, env: Mapping[str, str], mode: str = "client") -> Net:
    connect = tuple(args.connect or ()) or _split(env.get(ENV_CONNECT))
    listen = tuple(args.listen or ()) or _split(env.get(ENV_LISTEN))
    if mode == "client" and not connect:
        connect = (DEFAULT_ROUTER,)
    # Off by default: it cannot fragment, so a message over one 64 KiB batch (a large realtime
    # net report) would be lost; measurements in docs/protocol.md, "QoS".
    lowlatency = args.lowlatency or env.get(ENV_LOWLATENCY, "0") in ("1", "true")
    for endpoint in connect + listen:
        if "/" not in endpoint:
            raise UserError(f"endpoint {endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/HOST:7447")
    return Net(mode, connect, listen, lowlatency)


def run_from_args(args: argparse.Namespace, env: Mapping[str, str]) -> Keys:
    run = args.run or env.get(ENV_RUN)
    if not run:
        raise UserError(f"no run id: pass --run RUN_ID or set {ENV_RUN}")
    if not valid_run_id(run):
        raise UserError(f"run id {run!r}: use 1-64 characters of [A-Za-z0-9_-]")
    return Keys(run)


def zenoh_config(net: Net) -> zenoh.Config:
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
    return config


# Zenoh's runtimes (rx, tx, acceptor, net, app) each start their own worker threads, and on
# loopback a message crosses several of them before it reaches Python. Handing all of them to
# the app runtime cut the round trip through the router from ~416 to ~255 us and a node's CPU
# per received message from ~100 to ~60 us here (docs/performance.md). Read by zenoh when the
# first session of the process opens; a ZENOH_RUNTIME set by the user wins. (Two app workers
# measured slower at N = 100.)
ENV_ZENOH_RUNTIME = "ZENOH_RUNTIME"
ZENOH_RUNTIME = (
    "(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app),"
    " app: (worker_threads: 1))"
)


def use_zenoh_runtime() -> None:
    """This process's Zenoh thread settings, unless the environment gives its own; call it
    before the first ``zenoh.open``."""
    os.environ.setdefault(ENV_ZENOH_RUNTIME, ZENOH_RUNTIME)


def open_session(net: Net) -> zenoh.Session:
    use_zenoh_runtime()
    try:
        return zenoh.open(zenoh_config(net))
    except zenoh.ZError as exc:
        where = ", ".join(net.connect or net.listen) or "(no endpoint)"
        raise UserError(f"cannot open a Zenoh session ({net.mode}) at {where}: {exc}") from None


# -- the run's configuration, served by the world ------------------------------------------


@dataclass(frozen=True)
class RunConfig:
    """What every node must agree on; the world serves it on ``world/config``."""

    loaded: LoadedScenario
    mode: str  # "lockstep" | "realtime"
    speed: float  # realtime: sim seconds per wall second
    agent_rate: float  # realtime: agent control rate, Hz of sim time
    coordinator_rate: float  # realtime: coordinator rate, Hz of sim time
    peer_timeout: float  # wall seconds a running node waits for a peer before it gives up
    recorder: bool  # whether the world waits for a recorder

    @property
    def scenario(self) -> Scenario:
        return self.loaded.scenario

    def to_body(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario.model_dump(mode="json"),
            "source": self.loaded.source,
            "text": self.loaded.text,
            "mode": self.mode,
            "speed": self.speed,
            "agent_rate": self.agent_rate,
            "coordinator_rate": self.coordinator_rate,
            "peer_timeout": self.peer_timeout,
            "recorder": self.recorder,
        }

    @staticmethod
    def from_body(body: dict[str, Any]) -> RunConfig:
        try:
            scenario = validate_scenario(body["scenario"], "world/config")
            loaded = LoadedScenario(scenario, str(body["source"]), str(body["text"]))
            config = RunConfig(
                loaded,
                str(body["mode"]),
                float(body["speed"]),
                float(body["agent_rate"]),
                float(body["coordinator_rate"]),
                float(body["peer_timeout"]),
                bool(body["recorder"]),
            )
        except (KeyError, TypeError, ValueError, ScenarioError) as exc:
            raise ProtocolError(f"bad run configuration from the world: {exc}") from None
        if config.mode not in MODES:
            raise ProtocolError(f"bad run configuration: mode {config.mode!r}")
        return config


MODES = ("lockstep", "realtime")


# -- what a node receives -------------------------------------------------------------------


@dataclass(frozen=True)
class Inbound:
    key: str
    message: Message
    payload: bytes
    recv_ns: int


@dataclass(frozen=True)
class Presence:
    member: str  # "world", "coordinator", "recorder", "agent/<i>"
    alive: bool


@dataclass(frozen=True)
class Request:
    """A query on one of the node's queryables; answer with :meth:`Runtime.reply`."""

    key: str
    body: dict[str, Any]
    query: zenoh.Query


@dataclass(frozen=True)
class Stop:
    signal: int


Event = Inbound | Presence | Request | Stop


def owner_of(keys: Keys, key: str) -> str | None:
    """The only sender allowed to publish on ``key`` (the ACL of docs/protocol.md)."""
    rest = key[len(keys.prefix) + 1 :].split("/")
    if rest[0] in ("world", "coordinator", "recorder"):
        return rest[0]
    if rest[0] == "agent" and len(rest) > 1:
        return f"agent/{rest[1]}"
    return None


def robot_of(keys: Keys, key: str) -> int | None:
    """The robot a per-robot key belongs to (agent/<i>/..., world/sensing/<i>)."""
    match key[len(keys.prefix) + 1 :].split("/"):
        case ["agent", robot, *_] if robot.isdigit():
            return int(robot)
        case ["world", "sensing", robot] if robot.isdigit():
            return int(robot)
    return None


@dataclass(frozen=True)
class Route:
    """What a key says about its messages: their kind, their only sender, their robot."""

    kind: str | None
    owner: str | None
    robot: int | None


MAX_ROUTES = 4096  # keys remembered per node; a peer inventing keys cannot grow it further


def pack(body: dict[str, Any]) -> bytes:
    return msgpack.packb({"ver": CONTROL_VERSION, **body}, use_bin_type=True)


def unpack(payload: bytes) -> dict[str, Any]:
    """A control payload (config, slot claim); raises ProtocolError."""
    try:
        body = msgpack.unpackb(payload, raw=False) if payload else {"ver": CONTROL_VERSION}
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise ProtocolError(f"not msgpack: {exc.__class__.__name__}") from None
    if not isinstance(body, dict) or body.get("ver") != CONTROL_VERSION:
        raise ProtocolError(f"expected a map with ver={CONTROL_VERSION}")
    return body


def log(member: str, text: str) -> None:
    """One line on stderr; the launcher prefixes each node's lines with its name."""
    print(text, file=sys.stderr, flush=True)


# -- the runtime -----------------------------------------------------------------------------


class LogicLock:
    """The node logic's one lock, held by whichever thread runs the logic; it knows its holder."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._holder: int | None = None

    def __enter__(self) -> LogicLock:
        self._lock.acquire()
        self._holder = threading.get_ident()
        return self

    def __exit__(self, *exc: object) -> None:
        self._holder = None
        self._lock.release()

    def held_here(self) -> bool:
        return self._holder == threading.get_ident()


@dataclass
class Counters:
    sent: Counter[str] = field(default_factory=Counter)
    received: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)  # "kind: reason"


class Runtime:
    """One Zenoh session for one node, with a single inbox and the node's liveliness token."""

    def __init__(self, net: Net, keys: Keys, member: str, clock: Callable[[], int] = time.time_ns):
        self.keys = keys
        self.member = member
        self.clock = clock
        self.counters = Counters()
        self.express = net.lowlatency
        self._inbox: queue.SimpleQueue[tuple[str, Any, Any, int]] = queue.SimpleQueue()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []
        self._token: zenoh.LivelinessToken | None = None
        self._logged_reasons: set[str] = set()
        self._routes: dict[str, Route] = {}
        self._previous_handlers: dict[int, Any] = {}
        # Realtime channel model (swarm/inject.py): messages held until their due wall time,
        # as (due_ns, order, Inbound, Decision) on one heap served by next(): no extra thread.
        self.injector: Any = None
        self._held: list[tuple[int, int, Inbound, Any]] = []
        self._held_order = 0
        self.lock = LogicLock()
        # Set by drive() while the node's loop runs: messages go straight to the node's handler
        # on Zenoh's thread. Unset (before and after the loop), they wait in the inbox.
        self._sink: Callable[[Inbound], None] | None = None
        self._kept_thread_states: set[int] = set()
        self._install_signals()
        self.session = open_session(net)

    # signals: a handler only enqueues a Stop, so the node stops at a clean point
    def _install_signals(self) -> None:
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous_handlers[signum] = signal.signal(signum, self._on_signal)

    def _on_signal(self, signum: int, _frame: object) -> None:
        self._inbox.put(("stop", signum, None, 0))  # SimpleQueue.put is reentrant

    def _keep_thread_state(self) -> None:
        """Give the calling Zenoh thread a Python thread state for good.

        pyo3 enters each callback on a Zenoh thread with PyGILState_Ensure and leaves it with
        PyGILState_Release, so without this CPython builds and frees a thread state (a
        gettid, an mmap'd frame stack and its munmap) around every single message: measured
        with strace here, one of each per received message. One extra Ensure that is never
        released keeps the thread's state alive between callbacks.
        """
        thread = threading.get_ident()
        if thread not in self._kept_thread_states:
            self._kept_thread_states.add(thread)
            ctypes.pythonapi.PyGILState_Ensure()

    # -- declarations
    def subscribe(self, key_expr: str) -> None:
        inbox, clock, keep = self._inbox, self.clock, self._keep_thread_state

        def on_sample(sample: zenoh.Sample) -> None:
            keep()
            key, payload, recv_ns = str(sample.key_expr), sample.payload.to_bytes(), clock()
            # Outside the node's loop, and for a message this node sent to itself (Zenoh
            # delivers it inside the put, with the lock held here), the main thread takes it.
            if self._sink is None or self.lock.held_here():
                inbox.put(("data", key, payload, recv_ns))
                return
            try:
                with self.lock:
                    self._receive(key, payload, recv_ns)
            except Exception as exc:  # a bug: raised on the main thread, not lost in pyo3
                inbox.put(("error", exc, None, 0))

        handler = zenoh.handlers.Callback(on_sample, indirect=False)
        self._declared.append(self.session.declare_subscriber(key_expr, handler))

    def watch_members(self) -> None:
        inbox, keys = self._inbox, self.keys

        def on_token(sample: zenoh.Sample) -> None:
            self._keep_thread_state()
            member = keys.member_of_alive(str(sample.key_expr))
            if member is not None:
                alive = sample.kind == zenoh.SampleKind.PUT
                inbox.put(("presence", member, alive, 0))

        handler = zenoh.handlers.Callback(on_token, indirect=False)
        sub = self.session.liveliness().declare_subscriber(
            self.keys.alive_all(), handler, history=True
        )
        self._declared.append(sub)

    def serve(self, key: str) -> None:
        """Declare a queryable whose queries arrive as :class:`Request` events."""
        inbox = self._inbox

        def on_query(query: zenoh.Query) -> None:
            self._keep_thread_state()
            payload = query.payload.to_bytes() if query.payload is not None else b""
            inbox.put(("query", key, (payload, query), 0))

        handler = zenoh.handlers.Callback(on_query, indirect=False)
        self._declared.append(self.session.declare_queryable(key, handler, complete=True))

    def announce(self) -> None:
        """Declare this node's liveliness token (after its subscriptions, so that a peer
        that sees the token can rely on the subscriptions being in place)."""
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.member))

    # -- sending
    def publish(self, key: str, message: Message) -> None:
        injector = self.injector
        if (
            injector is not None
            and isinstance(message, Tally)
            and key == self.keys.tally(self.member)
        ):
            # Every decision goes out before this node's tally, which then counts them.
            for _, _, _, decision in self._held:
                injector.record(decision, -1.0)  # held past the end: never released
            self._held.clear()
            self._report()
            injector.closed = True
            message = Tally(message.header, dict(self.counters.sent))
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self.session.declare_publisher(
                key,
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
                # express skips batching; on the batched transport it costs ~80 us per put
                express=self.express,
            )
            self._publishers[key] = publisher
        publisher.put(encode(message))
        self.counters.sent[key] += 1

    def _report(self) -> None:
        for key, net in self.injector.report(self.clock()):
            self.publish(key, net)

    def publish_all(self, outputs: list[tuple[str, Message]]) -> None:
        for key, message in outputs:
            self.publish(key, message)

    def reply(self, request: Request, body: dict[str, Any]) -> None:
        request.query.reply(request.key, pack(body))

    def refuse(self, request: Request, reason: str) -> None:
        request.query.reply_err(reason.encode())

    def answer(self, request: Request, answer: dict[str, Any] | str) -> None:
        """Reply with a body, or refuse with a reason (what ``Logic.on_request`` returns)."""
        if isinstance(answer, str):
            self.refuse(request, answer)
        else:
            self.reply(request, answer)

    def query(self, key: str, body: dict[str, Any], timeout: float) -> dict[str, Any] | str | None:
        """Ask a queryable; returns its reply body, its error text, or None if nobody answered."""
        replies = self.session.get(key, payload=pack(body), timeout=timeout)
        for reply in replies:
            if reply.ok is not None:
                try:
                    return unpack(reply.ok.payload.to_bytes())
                except ProtocolError as exc:
                    self.reject("reply", str(exc))
                    continue
            text = reply.err.payload.to_string()
            if text == ZENOH_TIMEOUT:
                # Zenoh's own error reply when the answer is late (a loaded world), not a
                # refusal (the world never refuses with that text): the caller asks again.
                continue
            return text
        return None

    # -- receiving
    def reject(self, kind: str, reason: str) -> None:
        label = f"{kind}: {reason}"
        self.counters.rejected[label] += 1
        if label not in self._logged_reasons:  # log each reason once, count the rest
            self._logged_reasons.add(label)
            log(self.member, f"rejected a {kind} message: {reason}")

    def next(self, timeout: float) -> Event | None:
        """The next event from the inbox, or None when ``timeout`` seconds pass without one or
        when :meth:`wake` is called (the caller then re-checks its state). Takes the lock while
        it decodes or releases a held message; never call it with the lock held."""
        deadline = time.monotonic() + max(timeout, 0.0)
        while True:
            remaining = deadline - time.monotonic()
            with self.lock:
                released, wait = self._release_held(remaining)
            if released is not None:
                return released
            try:
                item = self._inbox.get(timeout=max(wait, 0.0))
            except queue.Empty:
                if wait >= remaining:
                    return None
                continue  # a held message is due
            with self.lock:
                event = self._event_of(*item)
            if event is not None or item[0] == "wake":
                return event
            if remaining <= 0:
                return None

    def wake(self) -> None:
        """Make the main thread's :meth:`next` return (safe from any thread, and reentrant)."""
        self._inbox.put(("wake", None, None, 0))

    def _release_held(self, remaining: float) -> tuple[Inbound | None, float]:
        """A held message that is due, or how long to wait for the next one (lock held)."""
        if not self._held:
            return None, remaining
        now_ns = self.clock()
        due_ns, _, held, decision = self._held[0]
        if due_ns > now_ns:
            return None, min(remaining, (due_ns - now_ns) / 1e9)
        heapq.heappop(self._held)
        measured = (now_ns - held.message.header.stamp_ns) / 1e9
        self.injector.record(decision, measured)
        if self.injector.full():
            self._report()
        return held, 0.0

    def _event_of(self, tag: str, a: Any, b: Any, recv_ns: int) -> Event | None:
        """What an inbox entry means, or None for nothing to act on (lock held)."""
        if tag == "data":
            return self._admit(a, b, recv_ns)
        if tag == "presence":
            return Presence(a, b)
        if tag == "query":
            payload, query = b
            try:
                return Request(a, unpack(payload), query)
            except ProtocolError as exc:
                self.reject("query", str(exc))
                query.reply_err(f"bad request: {exc}".encode())
        elif tag == "stop":
            return Stop(a)
        elif tag == "error":
            raise a
        return None

    def _receive(self, key: str, payload: bytes, recv_ns: int) -> None:
        """A sample on Zenoh's thread, lock held: decoded, then handled, held or dropped."""
        sink = self._sink
        if sink is None:  # the loop ended while this callback waited for the lock
            self._inbox.put(("data", key, payload, recv_ns))
            return
        event = self._admit(key, payload, recv_ns)
        if event is not None:
            sink(event)
        elif self.injector is not None:
            self.wake()  # a message it held may be due before the main thread's wait ends

    def _admit(self, key: str, payload: bytes, recv_ns: int) -> Inbound | None:
        """A sample decoded and through the channel model: the event to handle now, or None
        (rejected, lost, or held for later)."""
        event = self._decode(key, payload, recv_ns)
        if event is not None and self.injector is not None:
            return self._inject(event)
        return event

    def _inject(self, event: Inbound) -> Inbound | None:
        """Apply the channel model to a received message: drop it, or hold it."""
        injector = self.injector
        decision = injector.decide(event.message.kind, event.key, event.message.header.tick)
        if decision is None:
            return event  # not on a modelled link (end, tally, or a perfect fast path)
        if decision.lost:
            injector.record(decision, -1.0)
            if injector.full():
                self._report()
            return None
        self._held_order += 1
        entry = (event.recv_ns + decision.delay_ns, self._held_order, event, decision)
        heapq.heappush(self._held, entry)
        return None

    def _route(self, key: str) -> Route:
        route = self._routes.get(key)
        if route is None:
            keys = self.keys
            route = Route(keys.kind_of(key), owner_of(keys, key), robot_of(keys, key))
            if len(self._routes) < MAX_ROUTES:
                self._routes[key] = route
        return route

    def _decode(self, key: str, payload: bytes, recv_ns: int) -> Inbound | None:
        route = self._route(key)
        kind = route.kind
        if kind is None:
            self.reject("unknown", f"no message kind for key {key}")
            return None
        try:
            message = decode(kind, payload)
        except ProtocolError as exc:
            self.reject(kind, str(exc))
            return None
        if message.header.sender != route.owner:
            self.reject(kind, f"sender {message.header.sender!r} may not publish on {key}")
            return None
        robot = getattr(message, "robot", None)
        if robot is not None and robot != route.robot:
            self.reject(kind, f"robot {robot} does not match key {key}")
            return None
        self.counters.received[key] += 1
        return Inbound(key, message, payload, recv_ns)

    # -- shutdown
    def rejected_summary(self) -> str:
        total = sum(self.counters.rejected.values())
        if not total:
            return "no message rejected"
        parts = ", ".join(f"{n} x {r}" for r, n in sorted(self.counters.rejected.items()))
        return f"{total} messages rejected ({parts})"

    def close(self) -> None:
        try:
            if self._token is not None:
                self._token.undeclare()
            for entity in self._declared:
                entity.undeclare()
            # No publisher.undeclare() here: measured, undeclaring a publisher right after its
            # last put sometimes lost that message (a node's last net report before its tally);
            # session.close() undeclares them after the pending data has gone out.
        except zenoh.ZError:
            pass  # the session is going away anyway
        finally:
            self.session.close()
            for signum, previous in self._previous_handlers.items():
                signal.signal(signum, previous)

    def __enter__(self) -> Runtime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def fetch_config(rt: Runtime, timeout: float) -> RunConfig:
    """The run's configuration from the world, waiting for the world to come up."""
    body = wait_for(rt, lambda: rt.query(rt.keys.config(), {}, 1.0), timeout, "the config query")
    try:
        return RunConfig.from_body(body)
    except ProtocolError as exc:
        raise NodeFailure(str(exc)) from None


def wait_for(
    rt: Runtime,
    ask: Callable[[], dict[str, Any] | str | None],
    timeout: float,
    what: str,
) -> dict[str, Any]:
    """Repeat a query until it is answered (the world may start after this node)."""
    deadline = time.monotonic() + timeout
    while True:
        answer = ask()
        if isinstance(answer, dict):
            return answer
        if isinstance(answer, str):
            raise UserError(answer)
        if time.monotonic() >= deadline:
            raise NodeFailure(f"no answer from the world to {what} within {timeout:g} s")
        event = rt.next(0.2)  # also notices a Stop while waiting
        if isinstance(event, Stop):
            raise Interrupted(event.signal)


class NodeFailure(Exception):
    """A node cannot go on (a missing peer, a timeout); str() is the one-line reason."""


class Interrupted(Exception):
    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def node_main(member: str, body: Callable[[], int]) -> int:
    """Run a node's body: one-line errors, the right exit status, never a traceback."""
    try:
        return body()
    except NodeFailure as exc:
        log(member, f"error: {exc}")
        return EXIT_FAILED
    except Interrupted as exc:
        log(member, f"stopped by {exc}")
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        log(member, "interrupted")
        return EXIT_INTERRUPTED


def environment() -> Mapping[str, str]:
    """The process environment; read only in a node's main, never at import time."""
    return os.environ


# -- the one node loop ------------------------------------------------------------------------


class Rejected(Exception):
    """Raised by a handler for a valid message that does not fit (a stale tick, say)."""


Out = tuple[str, Message]
Handler = Callable[[Any], list[Out]]


@dataclass
class Logic:
    """What a node plugs into :func:`drive`: typed handlers and, optionally, a timer.

    Node classes subclass this; every method returns the messages to publish, so the
    logic runs and is tested without Zenoh.
    """

    finished: bool = False

    def handlers(self) -> dict[str, Handler]:
        return {}

    def on_presence(self, presence: Presence) -> list[Out]:
        return []

    def on_request(self, request: Request) -> dict[str, Any] | str:
        return f"{request.key}: not served by this node"

    def deadline(self) -> float | None:
        """Monotonic time of the next timer call, or None without a timer."""
        return None

    def on_timer(self, now: float) -> list[Out]:
        return []

    def on_stop(self) -> list[Out]:
        return []

    def stalled(self, idle: float) -> str | None:
        """A reason to give up after ``idle`` seconds without input, or None to keep waiting."""
        return None


def drive(rt: Runtime, logic: Logic) -> None:
    """Run ``logic`` until it is finished; raises NodeFailure or Interrupted.

    Messages are handled on Zenoh's thread as they arrive (:meth:`Runtime._receive`); this
    thread handles the rest (liveliness, queries, signals, timers, held messages) and gives up
    when the logic says it has stalled. Either thread runs the logic only with ``rt.lock``.
    """
    # Everything set up so far lives for the run: out of the cyclic collector's passes, which
    # would otherwise walk it again in the middle of some tick.
    gc.freeze()
    handlers = logic.handlers()
    last_input = time.monotonic()
    failure: list[Exception] = []  # what a handler raised, re-raised on this thread
    awaited: float | None = None  # the timer deadline this thread is waiting for

    def on_inbound(event: Inbound) -> None:  # lock held, on either thread
        nonlocal last_input
        if logic.finished or failure:
            return
        last_input = time.monotonic()
        kind = event.message.kind
        handler = handlers.get(kind)
        if handler is None:
            rt.reject(kind, f"not expected by {rt.member}")
            return
        try:
            rt.publish_all(handler(event))
        except Rejected as exc:
            rt.reject(kind, str(exc))
        except Exception as exc:  # a NodeFailure, or a bug: never lost on Zenoh's thread
            failure.append(exc)
        due = logic.deadline()
        if logic.finished or failure or (due is not None and (awaited is None or due < awaited)):
            rt.wake()  # the end, or a timer (realtime) that this message started or moved up

    def over() -> bool:  # lock held: from here on, messages wait in the inbox again
        if failure or logic.finished:
            rt._sink = None
        if failure:
            raise failure[0]
        return logic.finished

    with rt.lock:
        rt._sink = on_inbound
    try:
        while True:
            with rt.lock:
                if over():
                    return
                due = awaited = logic.deadline()
            now = time.monotonic()
            event = rt.next(POLL_S if due is None else min(POLL_S, due - now))
            with rt.lock:
                if over():
                    return  # no timer after the end: a node's tally must be its last message
                _handle(rt, logic, event, on_inbound)
                if logic.finished or failure:
                    continue
                now = time.monotonic()
                due = logic.deadline()
                if due is not None and now >= due:
                    rt.publish_all(logic.on_timer(now))
                elif event is None or not isinstance(event, Inbound):
                    reason = logic.stalled(now - last_input)
                    if reason is not None:
                        raise NodeFailure(reason)
    finally:
        with rt.lock:
            rt._sink = None


def _handle(
    rt: Runtime, logic: Logic, event: Event | None, on_inbound: Callable[[Inbound], None]
) -> None:
    """One event from the inbox, on the main thread with the lock held."""
    if isinstance(event, Inbound):
        on_inbound(event)
    elif isinstance(event, Presence):
        rt.publish_all(logic.on_presence(event))
    elif isinstance(event, Request):
        rt.answer(event, logic.on_request(event))
    elif isinstance(event, Stop):
        rt.publish_all(logic.on_stop())
        raise Interrupted(event.signal)
