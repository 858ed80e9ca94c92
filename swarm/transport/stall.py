"""How long a node waits for a peer's answer to the current tick before it counts that peer
as stalled: alive (its liveliness token is there) but making no progress, say SIGSTOPped, in
a debugger, swapped out or on a frozen VM (issue 26, docs/reliability.md "Stalled").

A stalled peer is lost by the same policy as a dead one. Each waiter judges what it waits
for, and a waiter further down the chain waits longer, so that the first node that makes no
progress is the one named: the coordinator waits STALL_TIMEOUT_S for a sensing robot's
repulsion, the agents (and the world) twice that for r_k, the world three times that for a
robot's command. The zenoh lease is 10 s: a stall is named well before the token would go.
"""

from __future__ import annotations

STALL_TIMEOUT_S = 1.5  # wall seconds: the coordinator's wait for a repulsion of its tick
RK_STALL_S = 2 * STALL_TIMEOUT_S  # an agent's (and the world's) wait for r_k of its tick
COMMAND_STALL_S = 3 * STALL_TIMEOUT_S  # the world's wait for a robot's command of its tick
