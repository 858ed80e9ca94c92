"""Reference-loop throughput: prints figures next to a machine baseline; asserts nothing.

    python bench/bench_reference.py

- baseline: the cost of one small numpy ufunc call on this machine, measured now, so the
  figures below can be read as "numpy calls per tick" on any machine;
- ticks/s of the closed loop (`swarm.sim.reference.simulate`) at N = 4 (paper-fig5, the full run,
  obstacles included) and N = 16, 100 (paper-fig5 scaled with --robots);
- ticks/s of `swarm simulate` end to end, trace writing included, for the same cases.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

from swarm.config.scenario import load_scenario, with_network_flags
from swarm.sim.reference import simulate

CASES = ((4, None), (16, 3000), (100, 3000))  # (robots, ticks; None = the whole scenario)
NETWORKS = (  # channel-model cases of docs/latency.md, "Cost"
    (),
    ("state=5ticks",),
    ("rk=3ticks",),
    ("state=50ms+-10ms,loss=2%",),
    ("state=50ms+-10ms,loss=2%", "repulsion=20ms+-5ms,loss=1%", "rk=30ms+-10ms,loss=1%",
     "command=20ms+-5ms,loss=1%"),
)  # fmt: skip
NETWORK_TICKS = 20_000  # 200 s of paper-fig5: formation and the first obstacles


def ufunc_call_us() -> float:
    a, b = np.ones(2), np.ones(2)
    number = 200_000
    return min(timeit.repeat(lambda: np.add(a, b), number=number, repeat=5)) / number * 1e6


def loop_rate(robots: int, ticks: int | None) -> tuple[int, float]:
    scenario = load_scenario("paper-fig5", robots=robots).scenario
    n = scenario.n_ticks if ticks is None else ticks
    best = 0.0
    for _ in range(3 if n <= 5000 else 1):
        started = time.perf_counter()
        for _record in simulate(scenario, n_ticks=n):
            pass
        best = max(best, n / (time.perf_counter() - started))
    return n, best


def network_cost_us(latency: tuple[str, ...]) -> float:
    loaded = with_network_flags(load_scenario("paper-fig5"), list(latency), seed=1)
    started = time.perf_counter()
    for _record in simulate(loaded.scenario, n_ticks=NETWORK_TICKS):
        pass
    return (time.perf_counter() - started) / NETWORK_TICKS * 1e6


def traced_rate(robots: int, ticks: int | None, directory: Path) -> float:
    scenario = load_scenario("paper-fig5", robots=robots).scenario
    n = scenario.n_ticks if ticks is None else ticks
    duration = n * scenario.sim.dt
    started = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "swarm.cli", "simulate", "paper-fig5", "--robots", str(robots),
         "--duration", repr(duration), "-o", str(directory / f"n{robots}.mcap"), "--no-progress"],
        check=True, stdout=subprocess.DEVNULL,
    )  # fmt: skip
    # Includes interpreter start-up and the closing analysis, so it is a lower bound.
    return n / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-trace", action="store_true", help="skip the end-to-end figures")
    args = parser.parse_args()
    call = ufunc_call_us()
    print(f"baseline: one small numpy ufunc call = {call:.2f} us on this machine")
    print(
        f"{'robots':>6} {'ticks':>7} {'loop ticks/s':>13} {'us/tick':>8} {'ufunc calls/tick':>17}"
    )
    for robots, ticks in CASES:
        n, rate = loop_rate(robots, ticks)
        per_tick = 1e6 / rate
        print(f"{robots:>6} {n:>7} {rate:>13,.0f} {per_tick:>8.1f} {per_tick / call:>17.0f}")
    print(f"\nchannel model, paper-fig5, {NETWORK_TICKS} ticks (us per tick):")
    for latency in NETWORKS:
        label = " ".join(latency) or "none (fast path)"
        print(f"{network_cost_us(latency):>8.0f}  {label}")
    if args.no_trace:
        return
    print("\nend to end (`swarm simulate`, trace + analysis + interpreter start-up included):")
    with tempfile.TemporaryDirectory() as tmp:
        for robots, ticks in CASES:
            rate = traced_rate(robots, ticks, Path(tmp))
            print(f"{robots:>6} robots: {rate:>9,.0f} ticks/s")


if __name__ == "__main__":
    main()
