"""swarm.transport.queues.get_within: a timed wait on a SimpleQueue that ends in time.

CPython 3.11's ``SimpleQueue.get(timeout=t)`` waits forever when its thread is preempted for
longer than ``t`` at the wrong moment (the module's docstring says where). Two busy processes
on the two cores make that preemption common: with ``get(timeout=1e-6)`` in place of
``get_within`` this test fails within a second here, after some 10,000 waits."""

from __future__ import annotations

import queue
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest

from swarm.transport.queues import get_within

HOGS = 2  # busy processes, one per core: the waiting thread is switched out now and then
WAITS_FOR_S = 3.0  # how long the waits go on
TIMEOUT_S = 1e-6  # each wait's timeout: shorter than a preemption, as a late tick's is
STUCK_S = 20.0  # no wait returned for this long: it would not have returned at all
WOKEN = object()  # what the watchdog puts in to end a wait that ignores its timeout

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def busy_cores() -> Iterator[None]:
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(HOGS)]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def test_a_wait_on_an_empty_queue_ends_at_its_timeout_under_load(busy_cores: None) -> None:
    inbox: queue.SimpleQueue[object] = queue.SimpleQueue()
    last_return = [time.monotonic()]
    done = threading.Event()

    def watchdog() -> None:
        while not done.wait(0.5):
            if time.monotonic() - last_return[0] > STUCK_S:
                inbox.put(WOKEN)
                return

    threading.Thread(target=watchdog, daemon=True).start()
    waits, end = 0, time.monotonic() + WAITS_FOR_S
    try:
        while time.monotonic() < end:
            inbox.put(1)
            assert get_within(inbox, 1.0) == 1  # a successful get leaves the lock free
            with pytest.raises(queue.Empty):
                woken = get_within(inbox, TIMEOUT_S)
                assert woken is not WOKEN, f"wait {waits} ignored its {TIMEOUT_S:g} s timeout"
            waits += 1
            last_return[0] = time.monotonic()
    finally:
        done.set()
    assert waits > 100  # it did wait, many times over


def test_it_returns_what_is_there_and_never_waits_on_a_negative_timeout() -> None:
    inbox: queue.SimpleQueue[str] = queue.SimpleQueue()
    inbox.put("first")
    inbox.put("second")
    assert get_within(inbox, -1.0) == "first"
    assert get_within(inbox, 0.0) == "second"
    with pytest.raises(queue.Empty):
        get_within(inbox, -1.0)
    with pytest.raises(queue.Empty):
        get_within(inbox, 0.05)
