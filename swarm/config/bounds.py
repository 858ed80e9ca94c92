"""Bounds on a run's size, checked when a scenario is loaded (the message says which and
why). The bounds on what a message may carry are in :mod:`swarm.wire.messages`."""

from __future__ import annotations

# The size of a run (checked when a scenario is loaded, with the reason in the message).
MAX_ROBOTS = 1000  # each robot is an OS process (~50 MiB RSS); start placement is O(N^2)
MAX_TICKS = 10_000_000  # duration / dt: ~6 h of lockstep at the ~500 ticks/s measured at N = 4
