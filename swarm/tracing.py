"""The messages of one closed-loop tick, exactly as the distributed nodes publish them.

The reference run writes these into its trace, so its layout matches the recorder's.
"""

from __future__ import annotations

from swarm.keys import Keys
from swarm.protocol import Command, Header, Message, Obstacles, Repulsion, Rk, Sensing, State
from swarm.reference import TickRecord
from world.model import sensed_by

WORLD = "world"
COORDINATOR = "coordinator"


def agent_name(robot: int) -> str:
    return f"agent/{robot}"


def tick_messages(keys: Keys, record: TickRecord, stamp_ns: int) -> list[tuple[str, Message]]:
    """(key, message) pairs in the order the lockstep protocol sends them within a tick."""
    obs, tick, t = record.obs, record.obs.tick, record.obs.t
    world = Header(tick, t, WORLD, stamp_ns)
    out: list[tuple[str, Message]] = [
        (keys.state(), State(world, obs.p, obs.v, obs.target_p, obs.target_v)),
        (keys.obstacles(), Obstacles(world, obs.obstacle_p, obs.obstacle_v)),
    ]
    n = obs.p.shape[0]
    for i in range(n):
        ids, p, v = sensed_by(obs, i)
        out.append((keys.sensing(i), Sensing(world, i, ids, p, v)))
    rep = record.repulsion
    for i in range(n):
        header = Header(tick, t, agent_name(i), stamp_ns)
        out.append(
            (
                keys.repulsion(i),
                Repulsion(header, i, float(rep.magnitude_sum[i]), float(rep.count[i])),
            )
        )
    ad = record.adaptation
    out.append((keys.rk(), Rk(Header(tick, t, COORDINATOR, stamp_ns), ad.r_k, ad.r_alpha, ad.k_d)))
    for i in range(n):
        header = Header(tick, t, agent_name(i), stamp_ns)
        out.append((keys.command(i), Command(header, i, record.u[i])))
    return out
