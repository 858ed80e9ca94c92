"""What the coordinator publishes: r_k^alpha and the two values eqs. 20-21 derive from it."""

from __future__ import annotations

from swarm.equations.adaptation import Adaptation
from swarm.wire.keys import Keys
from swarm.wire.members import COORDINATOR
from swarm.wire.messages import Header, Out, Rk


def rk_message(keys: Keys, tick: int, t: float, adaptation: Adaptation, stamp_ns: int) -> Out:
    header = Header(tick, t, COORDINATOR, stamp_ns)
    return keys.rk(), Rk(header, adaptation.r_k, adaptation.r_alpha, adaptation.k_d)
