"""Evidence for the model choices in docs/model.md; prints figures, asserts nothing.

    python scripts/model_checks.py            # all checks on paper-fig5 (about a minute)

1. dt convergence: the paper-fig5 trajectory at dt and dt/2, compared at common instants.
2. Integrators: zoh against the Euler variants at the default dt.
3. Eq. 24: the literal gain against the scaled reading (distance to target, first sensing).
4. Sensitivity of the shrink to c (eq. 19) and k_iv^o (eq. 9).
"""

from __future__ import annotations

import argparse

import numpy as np

from swarm.config.scenario import load_scenario
from swarm.sim.reference import simulate

DTS = (0.04, 0.02, 0.01, 0.005, 0.0025)


def trajectory(name: str, overrides: list[str], every: int = 1) -> dict[str, np.ndarray]:
    scenario = load_scenario(name, overrides).scenario
    p, rk, centroid_gap, sensed = [], [], [], []
    for record in simulate(scenario):
        if record.obs.tick % every == 0:
            obs = record.obs
            p.append(obs.p.copy())
            rk.append(record.adaptation.r_k)
            centroid_gap.append(float(np.linalg.norm(obs.p.mean(axis=0) - obs.target_p)))
            sensed.append(bool(obs.sensed.any()))
    dt = scenario.sim.dt * every
    return {
        "t": np.arange(len(rk)) * dt,
        "p": np.array(p),
        "rk": np.array(rk),
        "gap": np.array(centroid_gap),
        "sensed": np.array(sensed),
    }


def max_deviation(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> tuple[float, float]:
    n = min(len(a["t"]), len(b["t"]))
    dev = np.linalg.norm(a["p"][:n] - b["p"][:n], axis=-1).max(axis=1)
    k = int(np.argmax(dev))
    return float(dev[k]), float(a["t"][k])


def centroid_deviation(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> float:
    n = min(len(a["t"]), len(b["t"]))
    return float(np.linalg.norm(a["p"][:n].mean(axis=1) - b["p"][:n].mean(axis=1), axis=-1).max())


def first(times: np.ndarray, mask: np.ndarray) -> float | None:
    return float(times[np.argmax(mask)]) if mask.any() else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-fig5")
    args = parser.parse_args()
    name = args.scenario

    print(f"== 1. dt convergence ({name}, zoh; positions compared every 0.04 s)")
    runs = {dt: trajectory(name, [f"sim.dt={dt}"], every=round(0.04 / dt)) for dt in DTS}
    finest = runs[DTS[-1]]
    for dt in DTS[:-1]:
        dev, when = max_deviation(runs[dt], finest)
        centroid = centroid_deviation(runs[dt], finest)
        print(
            f"dt {dt:<6} vs {DTS[-1]}: max robot position deviation {dev:.3f} m "
            f"(t = {when:.0f} s), max centroid deviation {centroid:.3f} m"
        )
    dev, when = max_deviation(runs[0.01], runs[0.005])
    centroid = centroid_deviation(runs[0.01], runs[0.005])
    print(
        f"halving the default, dt 0.01 vs 0.005: max robot position deviation {dev:.3f} m "
        f"(t = {when:.0f} s), max centroid deviation {centroid:.3f} m"
    )

    print(f"\n== 2. integrators at dt = 0.01 against zoh at dt = 0.005 ({name}, every 0.04 s)")
    reference = runs[0.005]
    for integrator in ("zoh", "semi_implicit_euler", "explicit_euler"):
        run = trajectory(name, [f"sim.integrator={integrator}"], every=4)
        dev, when = max_deviation(run, reference)
        print(f"{integrator:<20} max position deviation {dev:.3e} m at t = {when:.2f} s")

    print(f"\n== 3. eq. 24 readings ({name})")
    for gain in ("scaled", "literal"):
        run = trajectory(name, [f"controller.target_gain={gain}"], every=100)
        sensed_at = first(run["t"], run["sensed"])
        print(
            f"{gain:<8} centroid-target distance {run['gap'][0]:.0f} m -> {run['gap'][-1]:.1f} m "
            f"after {run['t'][-1]:.0f} s; first obstacle sensed at "
            f"{'never' if sensed_at is None else f'{sensed_at:.0f} s'}; "
            f"r_k min {run['rk'].min():.2f}"
        )

    print(f"\n== 4. sensitivity of the shrink ({name})")
    for override in ("controller.c=0.5", "controller.c=1.0", "controller.c=2.0",
                     "controller.k_iv_o=0.5", "controller.k_iv_o=2.0"):  # fmt: skip
        run = trajectory(name, [override], every=10)
        shrunk = run["rk"] < 20.0 - 1e-9
        print(
            f"{override:<22} r_k min {run['rk'].min():6.2f}; shrunk {shrunk.mean() * 100:4.1f} % "
            f"of the run, from {first(run['t'], shrunk)} s"
        )


if __name__ == "__main__":
    main()
