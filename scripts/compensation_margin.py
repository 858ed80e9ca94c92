"""The lockstep margin of paper-fig5's rhombus when agents compensate (docs/latency.md).

Compensation carries each held position forward by its age a = n dt at its held velocity:
p + a v. Linearised, u = -K (x + a v) - C v, all n ticks old: the stiffness is unchanged and
the damping becomes C + a K. This prints, per delay n, the spectral radius of the lockstep
loop (swarm.analysis.stability.sampled_spectral_radius) with and without that extra damping.

    python scripts/compensation_margin.py
"""

from __future__ import annotations

from swarm.analysis.stability import linearise, rhombus, sampled_spectral_radius
from swarm.config.scenario import load_scenario


def main() -> None:
    scenario = load_scenario("paper-fig5").scenario
    ctrl, dt = scenario.controller, scenario.sim.dt
    r_k = ctrl.r0_alpha
    lin = linearise(ctrl, rhombus(r_k), r_k, "far")
    k, c = lin.stiffness, lin.damping
    print("ticks  radius(plain)  radius(compensated)")
    for n in range(18, 27):
        plain = sampled_spectral_radius(k, c, dt, n)
        compensated = sampled_spectral_radius(k, c + (n * dt) * k, dt, n)
        print(f"{n:>5}  {plain:>13.6f}  {compensated:>19.6f}")


if __name__ == "__main__":
    main()
