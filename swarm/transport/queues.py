"""A timed wait on a ``queue.SimpleQueue`` that ends when its timeout says.

CPython up to 3.12 can wait forever in ``SimpleQueue.get(timeout=t)`` on an empty queue
(Modules/_queuemodule.c, rewritten in 3.13). The queue's internal lock is free after every
successful get; the next get takes it at once, finds the queue still empty, and recomputes
the time left for its real wait. If the thread was preempted for longer than ``t`` in between
(the GIL is held, but the OS may still switch it out), the time left is negative, and a
negative timeout means "no timeout": the get returns only at the next put or signal. A realtime
node waits on its inbox with the milliseconds left to its next tick, so under load this
happened: the world stopped ticking for two minutes, until SIGUSR1 woke it, while its agents
went on (issue 22). ``get_nowait()`` on the empty queue takes that free lock and fails, so the
timed get that follows starts with the lock held and waits for a put at most ``timeout``.
"""

from __future__ import annotations

import queue
from typing import TypeVar

T = TypeVar("T")


def get_within(inbox: queue.SimpleQueue[T], timeout: float) -> T:
    """The next item, waiting at most ``timeout`` seconds; raises ``queue.Empty`` after that.

    One consumer at a time: a second one taking an item between the two calls would leave
    the lock free again."""
    try:
        return inbox.get_nowait()
    except queue.Empty:
        pass
    return inbox.get(timeout=max(timeout, 0.0))
