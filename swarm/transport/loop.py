"""The one node loop: a node's logic as typed handlers, driven by the runtime.

A node is a :class:`Logic`: handlers for its typed inputs, optionally a timer, each returning
the messages to publish. :func:`drive` runs it on a :class:`~swarm.transport.runtime.Runtime`
until it is finished, so node logic never touches Zenoh and is tested without it.
"""

from __future__ import annotations

import gc
import signal
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

from swarm.config.errors import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, UserError
from swarm.config.run import RunConfig, RunConfigError
from swarm.transport.events import Event, Inbound, Presence, Request, RouterLink, Stop
from swarm.transport.runtime import POLL_S, RouterLost, Runtime, log
from swarm.transport.wiring import Handler, Wiring, handlers_of, phase_keys
from swarm.wire.messages import Header, Out, Reason, Tally, max_payload

# A main-loop turn this much later than the last one, when a turn comes at least every
# POLL_S: the process itself was stopped (SIGSTOP, a debugger, a frozen VM), not its peers.
THAW_GAP_S = POLL_S + 1.5


def say(text: str) -> None:
    """A line a node's logic tells whoever runs it, on stdout (the launcher shows it under
    the node's name; its log lines go to stderr)."""
    print(text, flush=True)


class Rejected(Exception):
    """Raised by a handler for a valid message that does not fit (a stale tick, say)."""

    def __init__(self, text: str, reason: Reason = Reason.INCONSISTENT) -> None:
        super().__init__(text)
        self.reason = reason


@dataclass
class Logic:
    """What a node plugs into :func:`drive`: typed handlers and, optionally, a timer.

    Node classes subclass this and declare their :class:`~swarm.transport.wiring.Wiring`;
    every method returns the messages to publish, so the logic runs and is tested without
    Zenoh.
    """

    wiring: ClassVar[Wiring | None] = None
    finished: bool = False
    # set by a node that learns it was counted as stalled (a state lists it as lost): the
    # loop withdraws its liveliness token and declares it again, and the world readmits it
    announce_again: bool = False

    def handlers(self) -> dict[str, Handler]:
        """Message kind -> handler; by default, what the node's wiring says."""
        return {} if self.wiring is None else handlers_of(self, self.wiring)

    def on_presence(self, presence: Presence) -> list[Out]:
        return []

    def on_request(self, request: Request) -> dict[str, Any] | str:
        return f"{request.key}: not served by this node"

    def on_router(self, link: RouterLink) -> list[Out]:
        """The router went away, or is back (the runtime has resent the node's last
        messages by then); no peer is silent while it is away."""
        return []

    def deadline(self) -> float | None:
        """Monotonic time of the next timer call, or None without a timer."""
        return None

    def on_timer(self, now: float) -> list[Out]:
        return []

    def release_at(self) -> float | None:
        """Monotonic time the channel model next delivers a message it holds (realtime), or
        None when it holds nothing."""
        return None

    def on_release(self, now: float) -> list[Out]:
        """Handle what the channel model delivers by ``now``."""
        return []

    def on_stop(self) -> list[Out]:
        return []

    def stalled(self, idle: float) -> str | None:
        """A reason to give up after ``idle`` seconds without input, or None to keep waiting."""
        return None

    def on_thaw(self, now: float, frozen_s: float) -> None:
        """This node was stopped for ``frozen_s`` (SIGSTOP, a debugger, a frozen VM: the loop
        did not turn for THAW_GAP_S): whatever it waits for is waited for from ``now``, so
        that its own freeze is not counted as its peers' silence; a node stopped for longer
        than its peers wait for it was counted as stalled, and starts over."""


def drive(rt: Runtime, logic: Logic) -> None:
    """Run ``logic`` until it is finished; raises NodeFailure or Interrupted.

    Messages are handled on Zenoh's thread as they arrive (:meth:`Runtime._receive`); this
    thread handles the rest (liveliness, queries, signals, timers, held messages) and gives up
    when the logic says it has stalled. Either thread runs the logic only with ``rt.lock``.
    """
    # Everything set up so far lives for the run: out of the cyclic collector's passes, which
    # would otherwise walk it again in the middle of some tick.
    gc.freeze()
    loop = _Loop(rt, logic, logic.handlers(), time.monotonic())
    with rt.lock:
        rt._sink = loop.on_inbound
    try:
        while True:
            with rt.lock:
                if loop.over():
                    return
                due = loop.awaited = _wake_at(logic)
            now = time.monotonic()
            event = rt.next(POLL_S if due is None else min(POLL_S, due - now))
            with rt.lock:
                if loop.over():
                    return  # no timer after the end: a node's tally must be its last message
                loop.step(event)
    finally:
        with rt.lock:
            rt._sink = None


@dataclass
class _Loop:
    """What :func:`drive` keeps between events: the time of the last input, what a handler
    raised on Zenoh's thread (re-raised on the main one), the deadline being waited for."""

    rt: Runtime
    logic: Logic
    handlers: dict[str, Handler]
    last_input: float
    failure: list[Exception] = field(default_factory=list)
    awaited: float | None = None
    turned_at: float = field(default_factory=time.monotonic)  # the main thread's last turn

    def on_inbound(self, event: Inbound) -> None:  # lock held, on either thread
        rt, logic = self.rt, self.logic
        if logic.finished or self.failure:
            return
        self.last_input = time.monotonic()
        kind = event.message.kind
        handler = self.handlers.get(kind)
        if handler is None:
            rt.reject(Reason.UNEXPECTED, event.key, f"a {kind} is not expected by {rt.member}")
            return
        try:
            rt.publish_all(handler(event))
        except Rejected as exc:
            rt.reject(exc.reason, event.key, str(exc))
        except Exception as exc:  # a NodeFailure, or a bug: never lost on Zenoh's thread
            self.failure.append(exc)
        due, awaited = _wake_at(logic), self.awaited
        moved_up = due is not None and (awaited is None or due < awaited)
        if logic.finished or self.failure or moved_up or logic.announce_again:
            rt.wake()  # the end, a timer or a held message moved up, or a token to redeclare

    def over(self) -> bool:  # lock held: from here on, messages wait in the inbox again
        if self.failure or self.logic.finished:
            self.rt._sink = None
        if self.failure:
            raise self.failure[0]
        return self.logic.finished

    def step(self, event: Event | None) -> None:
        """One turn of the main thread, lock held: the event, then the timers."""
        rt, logic = self.rt, self.logic
        now = time.monotonic()
        if now - self.turned_at > THAW_GAP_S:  # this process itself was stopped meanwhile
            self.last_input = now
            logic.on_thaw(now, now - self.turned_at)
        self.turned_at = now
        _handle(rt, logic, event, self.on_inbound)
        if isinstance(event, RouterLink) and event.up:
            self.last_input = time.monotonic()  # silence is counted from the return
        if logic.finished or self.failure:
            return
        now = time.monotonic()
        release = logic.release_at()
        if release is not None and now >= release:
            rt.publish_all(logic.on_release(now))
        due = logic.deadline()
        if due is not None and now >= due:
            rt.publish_all(logic.on_timer(now))
        elif rt.router_away():
            pass  # nobody is silent while the router is away: --router-timeout
        elif event is None or not isinstance(event, Inbound):
            reason = logic.stalled(now - self.last_input)
            if reason is not None:
                raise NodeFailure(reason)
        if logic.announce_again:  # it learnt it was counted as stalled: back as a restart
            logic.announce_again = False
            rt.announce_again()


def tally_after(header: Header, sent: Counter[str], before: list[Out]) -> Tally:
    """A node's tally: what it has sent, counting ``before`` (its last messages, published
    just ahead of the tally: the net reports of its channel model)."""
    counts = Counter(sent)
    counts.update(key for key, _ in before)
    return Tally(header, dict(counts))


def _wake_at(logic: Logic) -> float | None:
    """When the loop must next call the logic without input: its timer, or a held message."""
    times = [t for t in (logic.deadline(), logic.release_at()) if t is not None]
    return min(times) if times else None


def _handle(
    rt: Runtime, logic: Logic, event: Event | None, on_inbound: Callable[[Inbound], None]
) -> None:
    """One event from the inbox, on the main thread with the lock held."""
    if isinstance(event, Inbound):
        on_inbound(event)
    elif isinstance(event, Presence):
        rt.publish_all(logic.on_presence(event))
    elif isinstance(event, RouterLink):
        rt.publish_all(logic.on_router(event))
    elif isinstance(event, Request):
        rt.answer(event, logic.on_request(event))
    elif isinstance(event, Stop):
        rt.publish_all(logic.on_stop())
        # Nothing after the tally: a message whose callback waits for the lock right now
        # must find the loop over (under a SIGTERM to every agent at once, one published a
        # command after its tally, issue 14).
        logic.finished = True
        rt._sink = None
        raise Interrupted(event.signal)


def fetch_config(rt: Runtime, timeout: float) -> RunConfig:
    """The run's configuration from the world, waiting for the world to come up."""
    return fetch_run(rt, timeout)[0]


def fetch_run(rt: Runtime, timeout: float) -> tuple[RunConfig, bool]:
    """The run's configuration, and whether the run has started: a node that comes up in a
    started run is a restart, and joins it (docs/protocol.md)."""
    body = wait_for(rt, lambda: rt.query(rt.keys.config(), {}, 1.0), timeout, "the config query")
    try:
        config = RunConfig.from_body(body)
    except RunConfigError as exc:
        raise NodeFailure(str(exc)) from None
    limit_to(rt, config)
    return config, body.get("started") is True


def limit_to(rt: Runtime, config: RunConfig) -> None:
    """What this run's messages can be: no larger than its largest, no tick past its last."""
    scenario = config.scenario
    rt.limit(max_payload(scenario.n_robots, len(scenario.obstacles)), scenario.n_ticks)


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


def node_main(member: str, body: Callable[[], int]) -> int:
    """Run a node's body: one-line errors, the right exit status, never a traceback."""
    try:
        return body()
    except (NodeFailure, RouterLost) as exc:
        log(member, f"error: {exc}")
        return EXIT_FAILED
    except Interrupted as exc:  # asked to stop (swarm run's Ctrl-C, a container's stop)
        log(member, f"stopped by {exc}")
        return EXIT_OK
    except KeyboardInterrupt:
        log(member, "interrupted")
        return EXIT_INTERRUPTED


def subscribe(
    rt: Runtime, wiring: Wiring, config: RunConfig | None, robot: int | None = None
) -> None:
    """Subscribe one phase of ``wiring``'s inputs (:func:`~swarm.transport.wiring.phase_keys`);
    the first phase also declares the node's queryables."""
    for key in phase_keys(wiring, rt.keys, config, robot):
        rt.subscribe(key)
    if config is None:
        for served in wiring.serves:
            rt.serve(served.build(rt.keys))
