"""Eq. 14's step for all rows, with glibc's allocator defaults and with the reference's
setting (`swarm.sim.reference.keep_freed_blocks`): prints figures, asserts nothing.

    python bench/bench_neighbour_step.py

Each case runs in a fresh process (the allocator setting cannot be undone within one), on the
first state of paper-fig5 scaled to N robots with eq. 19's r_k for a tick in which nothing is
sensed. The defaults are the baseline, measured in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

MODES = ("glibc defaults", "keep_freed_blocks")
ROBOTS = (16, 100)
REPEATS = 400


def measure(robots: int, mode: str) -> float:
    """Median µs of one all-rows neighbour_force call."""
    import numpy as np

    from swarm.config.scenario import load_scenario
    from swarm.equations.adaptation import unsensed
    from swarm.equations.forces import neighbour_force
    from swarm.equations.world_model import WorldModel
    from swarm.sim.reference import keep_freed_blocks

    if mode == "keep_freed_blocks":
        keep_freed_blocks()
    scenario = load_scenario("paper-fig5", [], robots=robots).scenario
    obs = WorldModel(scenario).observe()
    adaptation = unsensed(scenario.controller)
    rows = np.arange(robots)
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        neighbour_force(obs.p, obs.v, rows, obs.p, obs.v, adaptation.r_alpha, adaptation.k_d,
                        scenario.controller)  # fmt: skip
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", nargs=2, metavar=("ROBOTS", "MODE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        print(f"{measure(int(args.case[0]), args.case[1]):.1f}")
        return
    print(
        f"{'robots':>6}  "
        + "  ".join(f"{mode:>18}" for mode in MODES)
        + "   (µs per all-rows step)"
    )
    for robots in ROBOTS:
        figures = []
        for mode in MODES:
            out = subprocess.run([sys.executable, __file__, "--case", str(robots), mode],
                                 check=True, capture_output=True, text=True)  # fmt: skip
            figures.append(float(out.stdout))
        ratio = figures[0] / figures[1]
        print(f"{robots:>6}  " + "  ".join(f"{f:>18.1f}" for f in figures) + f"   x{ratio:.2f}")


if __name__ == "__main__":
    main()
