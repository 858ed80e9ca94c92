"""The reference run as a :class:`~swarm.trace.reader.RunData`, in memory, without a trace.

``swarm sweep`` and ``swarm theory`` judge runs that nobody asked to keep: writing the
33 MB trace of a 600 s paper-fig5 run and reading it back costs several times the run
itself. This builds, from the reference's records, the arrays :func:`~swarm.trace.reader.
read_run` would have read from that trace (the wire codec carries float64 unchanged), so the
analysis and the judgement of a point are the same either way (tests/unit/test_rundata.py).
"""

from __future__ import annotations

import json

import numpy as np

from swarm.config.scenario import LoadedScenario
from swarm.sim.reference import simulate
from swarm.trace.reader import RunData
from swarm.trace.writer import network_metadata


def reference_run(loaded: LoadedScenario, run_id: str) -> RunData:
    """Run the reference on ``loaded`` and return its ticks as read_run returns a trace's
    (commands included, as ``read_run(commands=True)``)."""
    scenario = loaded.scenario
    n, m, total = scenario.n_robots, len(scenario.obstacles), scenario.n_ticks
    t = np.empty(total)
    p = np.empty((total, n, 2))
    v = np.empty((total, n, 2))
    target_p = np.empty((total, 2))
    target_v = np.empty((total, 2))
    obstacle_p = np.empty((total, m, 2))
    rk = np.empty((total, 3))
    u = np.empty((total, n, 2))
    sensed = np.empty((total, n), dtype=np.int64)
    for k, record in enumerate(simulate(scenario)):
        obs = record.obs
        t[k] = obs.t
        p[k], v[k] = obs.p, obs.v
        target_p[k], target_v[k] = obs.target_p, obs.target_v
        obstacle_p[k] = obs.obstacle_p
        ad = record.adaptation
        rk[k] = (ad.r_k, ad.r_alpha, ad.k_d)
        u[k] = record.u
        sensed[k] = obs.sensed.sum(axis=1)
    config = json.loads(json.dumps(scenario.model_dump(mode="json"), sort_keys=True))
    return RunData(
        tick=np.arange(total, dtype=np.int64),
        t=t,
        p=p,
        v=v,
        target_p=target_p,
        target_v=target_v,
        obstacle_p=obstacle_p,
        r_k=rk[:, 0].copy(),
        r_alpha=rk[:, 1].copy(),
        k_d=rk[:, 2].copy(),
        u=u,
        sensed_count=sensed,
        metadata={
            "run_id": run_id,
            "scenario": scenario.meta.name,
            "mode": "lockstep",
            "robots": str(n),
            **network_metadata(loaded),
        },
        config=config,
        channel_counts={},
    )
