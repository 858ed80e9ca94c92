"""The one node runtime: a node's Zenoh session, its inbox, its liveliness token, its signals.

Every node (world, agent, coordinator, recorder) is a single thread of typed handlers; this
module wires them to Zenoh so that no node repeats a codec or a signal handler. The session's
config is :mod:`swarm.transport.session`'s, the loop that runs a node's logic on this runtime
is :mod:`swarm.transport.loop`'s.

Receive path: each subscription is a callback that runs on Zenoh's own network thread
(``indirect=False``, so no extra Python thread per subscriber). Once the node's loop
(:func:`swarm.transport.loop.drive`) runs, that callback decodes the sample with
:func:`swarm.wire.messages.decode` (the one validation layer), checks that the key's owner sent
it and runs the node's handler right there, publishing its outputs from the same thread: one
thread wake-up per message instead of three (docs/performance.md). That thread never waits for
the lock: while the main thread holds it (or earlier samples wait), a sample goes to the inbox
and the main thread handles it, in order (issue 29). A bad message is counted per reason and
dropped, never raised. Liveliness changes, queries, signals and timers go through one queue to
the main thread. Both threads run node logic only under the runtime's one lock, so node logic
never runs concurrently with itself.

Publishing is reliable with ``CongestionControl.BLOCK`` (lockstep must not lose a message).
The transport is Zenoh's default batched one; ``--lowlatency`` (on every node of a run, router
included) selects the low-latency transport, see docs/protocol.md for the measurements.
"""

from __future__ import annotations

import ctypes
import queue
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import zenoh

from swarm.transport.endpoints import Endpoints
from swarm.transport.events import Event, Inbound, Presence, Request, RouterLink, Stop
from swarm.transport.queues import get_within
from swarm.transport.session import open_session
from swarm.wire.control import pack, unpack
from swarm.wire.keys import Keys
from swarm.wire.messages import (
    MAX_KEY_CHARS,
    MAX_REJECTED_KEYS,
    OTHER_KEY,
    Message,
    ProtocolError,
    Reason,
    Tally,
    decode,
    encode,
)

POLL_S = 0.5  # longest a node blocks before it re-checks its deadlines
ZENOH_TIMEOUT = "Timeout"  # the error payload zenoh-python 1.x yields for a query that timed out


# -- what waits in the inbox for the main thread ------------------------------------------


@dataclass(frozen=True)
class _Data:
    """A sample that arrived while no handler ran on Zenoh's thread."""

    key: str
    payload: bytes
    recv_ns: int


@dataclass(frozen=True)
class _Query:
    key: str
    payload: bytes
    query: zenoh.Query


@dataclass(frozen=True)
class _Failure:
    """What a handler raised on Zenoh's thread, re-raised on the main thread."""

    error: Exception


class _Wake:
    """Makes :meth:`Runtime.next` return so the main thread re-checks its state."""


_WAKE = _Wake()
_Item = _Data | _Query | _Failure | _Wake | Presence | Stop


@dataclass(frozen=True)
class Route:
    """What a key says about its messages: their kind, their only sender, their robot."""

    kind: str | None
    owner: str | None
    robot: int | None


MAX_ROUTES = 4096  # keys remembered per node; a peer inventing keys cannot grow it further
# Before a node knows its run's size: the largest payload it decodes (then max_payload(N, M)).
DEFAULT_MAX_PAYLOAD = 1 << 20
NO_TICK_LIMIT = 2**63 - 1
ROUTER_LOSS_S = 0.5  # how long a departure is checked against the router's loss
# While the router is away, or a departure is checked against its loss: how often the
# session is asked for its router.
ROUTER_POLL_S = 0.05
# After the router is back: how long a node waits for the members it had before (their
# sessions reconnect on their own retry), and then how long before it resends, so that
# their redeclared subscriptions have reached the router.
MEMBERS_RETURN_S = 5.0
RESEND_SETTLE_S = 0.2
# After a router loss, an exact copy of the last payload received on a key is a resend
# (docs/reliability.md): dropped as a no-op, counted in Counters.resent, for this long
# after the resends of the reconnect have gone out.
RESEND_WINDOW_S = 10.0
REJECT_LOG_PERIOD_S = 5.0  # at most one summary line of rejections per this many seconds


def log(member: str, text: str) -> None:
    """One line on stderr; the launcher prefixes each node's lines with its name."""
    print(text, file=sys.stderr, flush=True)


# -- the runtime -----------------------------------------------------------------------------


class RouterLost(Exception):
    """The client's router is gone; str() is the one-line reason."""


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

    def try_enter(self) -> bool:
        """Take the lock if it is free now, without waiting (then leave with ``__exit__``)."""
        if not self._lock.acquire(blocking=False):
            return False
        self._holder = threading.get_ident()
        return True

    def held_here(self) -> bool:
        return self._holder == threading.get_ident()


@dataclass
class Counters:
    sent: Counter[str] = field(default_factory=Counter)
    received: Counter[str] = field(default_factory=Counter)
    # (reason, key): at most MAX_REJECTED_KEYS distinct keys, the rest under OTHER_KEY
    rejected: Counter[tuple[Reason, str]] = field(default_factory=Counter)
    rejected_keys: set[str] = field(default_factory=set)
    resent: Counter[str] = field(default_factory=Counter)  # exact resends dropped, per key

    def reject(self, reason: Reason, key: str) -> None:
        key = key[:MAX_KEY_CHARS]
        if key not in self.rejected_keys:
            if len(self.rejected_keys) >= MAX_REJECTED_KEYS:
                key = OTHER_KEY
            else:
                self.rejected_keys.add(key)
        self.rejected[reason, key] += 1

    def rejected_by_reason(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {}
        for (reason, key), n in sorted(self.rejected.items()):
            out.setdefault(reason.value, {})[key] = n
        return out


class Runtime:
    """One Zenoh session for one node, with a single inbox and the node's liveliness token."""

    def __init__(
        self,
        net: Endpoints,
        keys: Keys,
        member: str,
        clock: Callable[[], int] = time.time_ns,
        handle_on_zenoh_thread: bool = True,
    ) -> None:
        self.keys = keys
        self.member = member
        self.clock = clock
        self.counters = Counters()
        self.express = net.lowlatency
        self.session_mode = net.mode
        self._inbox: queue.SimpleQueue[_Item] = queue.SimpleQueue()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []
        self._token: zenoh.LivelinessToken | None = None
        self._logged_reasons: set[Reason] = set()
        self._unlogged: Counter[Reason] = Counter()  # rejections since the last summary line
        self._next_reject_log = 0.0
        self.max_payload = DEFAULT_MAX_PAYLOAD
        self.max_tick = NO_TICK_LIMIT
        self._routes: dict[str, Route] = {}
        self._previous_handlers: dict[int, Any] = {}
        self.lock = LogicLock()
        # Set by drive() while the node's loop runs: messages go straight to the node's handler
        # on Zenoh's thread. Unset (before and after the loop), they wait in the inbox.
        self._sink: Callable[[Inbound], None] | None = None
        # Zenoh's receiving thread never waits (issue 29): it handles a sample only when the
        # lock is free and no earlier sample waits in the inbox, else it queues it for the main
        # thread. A receiving thread that waited for a lock held across a blocked put stopped
        # reading, and so did the peers it pushed back on. An observer (the recorder) queues
        # every sample: its writing never slows what the router forwards to the control loop.
        self._direct = handle_on_zenoh_thread
        self._backlog = 0  # samples in the inbox; while any waits, later ones queue behind it
        self._backlog_lock = threading.Lock()
        self._kept_thread_states: set[int] = set()
        # The router's loss and return (docs/reliability.md, "Router lost"): the last
        # payload sent and received per key (a reference each, no copy), who was there when
        # the router went, and the monotonic times of the loss, the return and the end of
        # the window in which an exact copy of the last payload is a resend.
        self.router_timeout = net.router_timeout
        self._last_sent: dict[str, bytes] = {}
        self._last_received: dict[str, bytes] = {}
        self._members: set[str] = set()
        self._awaited: set[str] = set()
        self._router_lost_at: float | None = None
        self._departures: list[tuple[float, Presence]] = []  # (due, departure) being checked
        self._router_back_at: float | None = None
        self._resends_until = 0.0
        self._install_signals()
        self.session = self._open(net)

    def _open(self, net: Endpoints) -> zenoh.Session:
        """The session, opened on a helper thread so that SIGINT/SIGTERM end the wait for an
        unreachable router at once (zenoh.open blocks up to the connect timeout in Rust)."""
        result: list[zenoh.Session | Exception] = []

        def opening() -> None:
            try:
                result.append(open_session(net))
            except Exception as exc:  # a UserError: re-raised here
                result.append(exc)

        thread = threading.Thread(target=opening, name="zenoh-open", daemon=True)
        thread.start()
        while thread.is_alive():
            try:
                item = get_within(self._inbox, 0.1)
            except queue.Empty:
                continue
            if isinstance(item, Stop):
                for signum, previous in self._previous_handlers.items():
                    signal.signal(signum, previous)
                raise KeyboardInterrupt  # node_main: "interrupted", status 130
            self._inbox.put(item)  # nothing else can arrive before the session exists
        thread.join()
        if isinstance(result[0], Exception):
            for signum, previous in self._previous_handlers.items():
                signal.signal(signum, previous)
            raise result[0]
        return result[0]

    def limit(self, max_payload: int, max_tick: int) -> None:
        """Once the run's size is known: drop any payload over ``max_payload`` bytes before
        decoding it, and reject any message whose tick is past ``max_tick`` (the run's last)."""
        self.max_payload, self.max_tick = max_payload, max_tick

    # signals: a handler only enqueues a Stop, so the node stops at a clean point
    def _install_signals(self) -> None:
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous_handlers[signum] = signal.signal(signum, self._on_signal)

    def _on_signal(self, signum: int, _frame: object) -> None:
        self._inbox.put(Stop(signum))  # SimpleQueue.put is reentrant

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
            # Outside the node's loop, while the lock is taken (by the main thread, or by this
            # one: a message this node sent to itself comes inside the put) or while earlier
            # samples wait in the inbox, the main thread takes it, in order.
            if self._direct and self._sink is not None and self.lock.try_enter():
                try:
                    if not self._backlog:
                        self._receive(key, payload, recv_ns)
                        return
                except Exception as exc:  # a bug: raised on the main thread, not lost in pyo3
                    inbox.put(_Failure(exc))
                    return
                finally:
                    self.lock.__exit__()
            self._queue_data(_Data(key, payload, recv_ns))

        handler = zenoh.handlers.Callback(on_sample, indirect=False)
        self._declared.append(self.session.declare_subscriber(key_expr, handler))

    def _queue_data(self, data: _Data) -> None:
        with self._backlog_lock:
            self._backlog += 1
        self._inbox.put(data)

    def _dequeued(self) -> None:
        with self._backlog_lock:
            self._backlog -= 1

    def watch_members(self) -> None:
        inbox, keys = self._inbox, self.keys

        def on_token(sample: zenoh.Sample) -> None:
            self._keep_thread_state()
            member = keys.member_of_alive(str(sample.key_expr))
            if member is not None:
                alive = sample.kind == zenoh.SampleKind.PUT
                if not alive and self.session_mode == "client":
                    # Maybe the router's loss: from now on an exact copy of the last
                    # payload on a key is a resend (closed again if it was a departure).
                    self._resends_until = float("inf")
                inbox.put(Presence(member, alive))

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
            inbox.put(_Query(key, payload, query))

        handler = zenoh.handlers.Callback(on_query, indirect=False)
        self._declared.append(self.session.declare_queryable(key, handler, complete=True))

    def announce(self) -> None:
        """Declare this node's liveliness token (after its subscriptions, so that a peer
        that sees the token can rely on the subscriptions being in place)."""
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.member))

    def announce_again(self) -> None:
        """Withdraw and declare this node's token again: a node that learns it was counted as
        stalled (docs/reliability.md) comes back as a restart does, and the world, seeing the
        token return, readmits it at its next state."""
        if self._token is not None:
            self._token.undeclare()
        self.announce()

    # -- sending
    def publish(self, key: str, message: Message) -> None:
        if isinstance(message, Tally) and key == self.keys.tally(self.member):
            # A node's tally carries what it rejected, so the trace holds it.
            message = Tally(message.header, message.counts, self.counters.rejected_by_reason())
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
        payload = encode(message)
        publisher.put(payload)
        self.counters.sent[key] += 1
        self._last_sent[key] = payload

    def _resend(self) -> int:
        """After the router's return: this node's last payload on each key, again, in the
        order the keys were first published. Not counted as sent: the receivers (and the
        recorder) drop a copy of what they already hold (docs/reliability.md)."""
        for key, payload in self._last_sent.items():
            self._publishers[key].put(payload)
        return len(self._last_sent)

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
                    self.reject(exc.reason, key, f"a reply: {exc}")
                    continue
            text = cast(zenoh.ReplyError, reply.err).payload.to_string()  # not ok: an error
            if text == ZENOH_TIMEOUT:
                # Zenoh's own error reply when the answer is late (a loaded world), not a
                # refusal (the world never refuses with that text): the caller asks again.
                continue
            return text
        return None

    # -- receiving
    def reject(self, reason: Reason, key: str, detail: str) -> None:
        """Count a rejected message under its reason and key; log the first of each reason
        with its detail, then at most one summary line per REJECT_LOG_PERIOD_S. Memory and
        output stay bounded whatever arrives (Counters.reject caps the keys)."""
        self.counters.reject(reason, key)
        if reason not in self._logged_reasons:
            self._logged_reasons.add(reason)
            log(self.member, f"rejected ({reason.value}) on {key[:MAX_KEY_CHARS]}: {detail[:300]}")
            return
        self._unlogged[reason] += 1
        now = time.monotonic()
        if now >= self._next_reject_log:
            self._next_reject_log = now + REJECT_LOG_PERIOD_S
            parts = ", ".join(f"{r.value} {n}" for r, n in sorted(self._unlogged.items()))
            log(self.member, f"rejected {sum(self._unlogged.values())} more messages ({parts})")
            self._unlogged.clear()

    def next(self, timeout: float) -> Event | None:
        """The next event from the inbox, or None when ``timeout`` seconds pass without one or
        when :meth:`wake` is called (the caller then re-checks its state). Takes the lock while
        it decodes a message; never call it with the lock held."""
        deadline = time.monotonic() + max(timeout, 0.0)
        while True:
            remaining = deadline - time.monotonic()
            wait = remaining
            with self.lock:
                watched = self._watch_router()
                watching = self._router_lost_at is not None or bool(self._departures)
            if watched is not None:
                return watched
            if watching:
                wait = min(wait, ROUTER_POLL_S)
            try:
                item = get_within(self._inbox, wait)
            except queue.Empty:
                if wait >= remaining:
                    return None
                continue  # time to look at the router again
            with self.lock:
                event = self._event_of(item)
            if event is not None or item is _WAKE:
                return event
            if remaining <= 0:
                return None

    def wake(self) -> None:
        """Make the main thread's :meth:`next` return (safe from any thread, and reentrant)."""
        self._inbox.put(_WAKE)

    def _event_of(self, item: _Item) -> Event | None:
        """What an inbox entry means, or None for nothing to act on (lock held)."""
        if isinstance(item, _Data):
            try:
                if self._sink is not None:  # handled here as Zenoh's thread would have
                    self._receive(item.key, item.payload, item.recv_ns)
                    return None
                return self._decode(item.key, item.payload, item.recv_ns)
            finally:
                self._dequeued()
        if isinstance(item, Presence):
            return self._presence(item)
        if isinstance(item, Stop):
            return item
        if isinstance(item, _Query):
            try:
                return Request(item.key, unpack(item.payload), item.query)
            except ProtocolError as exc:
                self.reject(exc.reason, item.key, f"a query: {exc}")
                item.query.reply_err(f"bad request: {exc}".encode())
        elif isinstance(item, _Failure):
            raise item.error
        return None

    # -- the router's loss and return (lock held)
    def _presence(self, presence: Presence) -> Event | None:
        """A token's change. A departure waits ROUTER_LOSS_S in ``_departures``: every
        token vanishes with the router, and their removal can reach this thread before the
        session has dropped the router. While the router is away no departure is reported."""
        if presence.alive:
            self._members.add(presence.member)
            # a token withdrawn and declared again (announce_again) is no departure
            if self._departures:
                kept = [(d, p) for d, p in self._departures if p.member != presence.member]
                self._departures = kept
                if not kept and self._router_lost_at is None:
                    self._resends_until = 0.0  # as for a departure: no router loss
            return presence
        if self._router_lost_at is not None:
            return None  # gone with the router; _router_link says if it does not come back
        if self.session_mode != "client":
            self._members.discard(presence.member)
            return presence
        if self._router_gone():
            return self._lose_router()
        self._departures.append((time.monotonic() + ROUTER_LOSS_S, presence))
        return None

    def _watch_router(self) -> Event | None:
        """The router's loss or return, or a departure that is not the router's loss."""
        if self._router_lost_at is not None:
            return self._router_link()
        if not self._departures:
            return None
        if self._router_gone():
            return self._lose_router()
        due, presence = self._departures[0]
        if time.monotonic() < due:
            return None
        del self._departures[0]
        self._members.discard(presence.member)
        if not self._departures:
            self._resends_until = 0.0  # members left: no router loss, no resends to expect
        return presence

    def _lose_router(self) -> RouterLink:
        self._router_lost_at = time.monotonic()
        self._router_back_at = None
        self._departures.clear()
        # whoever was there is awaited; only the tokens that come back count as there again
        self._awaited = self._members - {self.member}
        self._members = set()
        log(self.member, f"lost the connection to the router; waiting up to "
            f"{self.router_timeout:g} s for it to return (--router-timeout)")  # fmt: skip
        return RouterLink(False)

    def _router_link(self) -> RouterLink | None:
        """While the router is away: its return, once the members that were there before
        are back and have had RESEND_SETTLE_S to redeclare; raises RouterLost after
        --router-timeout. The members that do not return in MEMBERS_RETURN_S are reported
        as departures."""
        now = time.monotonic()
        lost_at = cast(float, self._router_lost_at)
        if self._router_back_at is None:
            if self._router_gone():
                if now - lost_at > self.router_timeout:
                    raise RouterLost(
                        f"lost the connection to the router, which did not return within "
                        f"{self.router_timeout:g} s (--router-timeout)"
                    )
                return None
            self._router_back_at = now
            log(self.member, f"reconnected to the router after {now - lost_at:.2f} s")
        back_at = self._router_back_at
        missing = self._awaited - self._members
        if missing and now - back_at < MEMBERS_RETURN_S:
            return None
        if now - back_at < RESEND_SETTLE_S:
            return None
        self._router_lost_at = self._router_back_at = None
        for member in sorted(missing):  # their tokens never came back: they left
            self._members.discard(member)
            self._inbox.put(Presence(member, False))
        resent = self._resend()
        self._resends_until = time.monotonic() + RESEND_WINDOW_S
        log(self.member, f"resumed after {now - lost_at:.2f} s without the router: resent "
            f"the last message on each of {resent} keys")  # fmt: skip
        return RouterLink(True, now - lost_at)

    def router_away(self) -> bool:
        """Whether the router is lost (or back but the run not resumed yet)."""
        return self._router_lost_at is not None

    def _router_gone(self) -> bool:
        """Whether this client's session has no router now."""
        if self.session_mode != "client":
            return False
        try:
            return not list(self.session.info.routers_zid())
        except zenoh.ZError:
            return True

    def _receive(self, key: str, payload: bytes, recv_ns: int) -> None:
        """A sample while the loop runs, lock held: decoded, then handled, held or dropped."""
        sink = self._sink
        if sink is None:  # the loop ended just before this callback took the lock
            self._queue_data(_Data(key, payload, recv_ns))
            return
        event = self._decode(key, payload, recv_ns)
        if event is not None:
            sink(event)

    def _route(self, key: str) -> Route:
        route = self._routes.get(key)
        if route is None:
            keys = self.keys
            route = Route(keys.kind_of(key), keys.owner_of(key), keys.robot_of(key))
            if len(self._routes) < MAX_ROUTES:
                self._routes[key] = route
        return route

    def _decode(self, key: str, payload: bytes, recv_ns: int) -> Inbound | None:
        if len(payload) > self.max_payload:  # before anything reads it
            self.reject(Reason.OVERSIZE, key, f"{len(payload)} bytes > {self.max_payload}")
            return None
        route = self._route(key)
        kind = route.kind
        if kind is None:
            self.reject(Reason.UNKNOWN_KEY, key, "no message kind for this key")
            return None
        try:
            message = decode(kind, payload)
        except ProtocolError as exc:
            self.reject(exc.reason, key, str(exc))
            return None
        if message.header.sender != route.owner:
            self.reject(Reason.SENDER, key, f"sender {message.header.sender!r} may not publish")
            return None
        robot = getattr(message, "robot", None)
        if robot is not None and robot != route.robot:
            self.reject(Reason.SENDER, key, f"robot {robot} does not match the key")
            return None
        if message.header.tick > self.max_tick:
            self.reject(Reason.FUTURE, key, f"tick {message.header.tick} > the run's last")
            return None
        if self._resends_until and payload == self._last_received.get(key):
            if time.monotonic() < self._resends_until:
                self.counters.resent[key] += 1  # a resend after the router's return: a no-op
                return None
            self._resends_until = 0.0  # the window is over: no comparison from here on
        if len(self._last_received) < MAX_ROUTES or key in self._last_received:
            self._last_received[key] = payload
        self.counters.received[key] += 1
        return Inbound(key, message, payload, recv_ns)

    # -- shutdown
    def rejected_summary(self) -> str:
        total = sum(self.counters.rejected.values())
        resent = sum(self.counters.resent.values())
        copies = f"; {resent} resent copies dropped (router lost)" if resent else ""
        if not total:
            return "no message rejected" + copies
        by_reason: Counter[str] = Counter()
        for (reason, _), n in self.counters.rejected.items():
            by_reason[reason.value] += n
        parts = ", ".join(f"{n} {r}" for r, n in sorted(by_reason.items()))
        keys = len(self.counters.rejected_keys)
        return f"{total} messages rejected on {keys} keys ({parts}){copies}"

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
