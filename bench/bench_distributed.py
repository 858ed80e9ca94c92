"""Distributed lockstep benchmark: prints figures, asserts nothing.

    python bench/bench_distributed.py [--robots 4 16 64 100] [--ticks 2000] [--no-full]
                                      [--no-dense] [--repeat K] [--secure]

For each N it starts a router, the world (no recorder), the coordinator and N agent
processes, and reports: lockstep ticks/s, start-up time (first process spawned -> first
tick), peak RSS (VmHWM) and private memory (USS) per agent, and CPU ms per tick per role
(/proc utime+stime deltas while the run ticks). Agents are forked by the launcher's zygote.

Rows: N = 4 runs the whole paper-fig5 (60,000 ticks, through the obstacles; --no-full: the
first --ticks); larger N run the first --ticks (N >= 64: a fifth) of paper-fig5 scaled up,
where no robot senses an obstacle yet. The "dense" rows (--no-dense to skip) set r^beta to
1,000 m, so every robot senses every obstacle in every tick and the protocol sends all
3N + 3 messages: the worst case. The baseline, measured in the same run with the same Zenoh
runtime settings as the nodes, is the round trip through the router between two clients.
--repeat K runs every row K times in K rounds (each with its own baseline) and ends with each
row's median, checked against the issue's targets (N = 4 whole run, N = 100).
--secure adds a "secure" row after each sparse one: the same run on the secure profile
(mTLS on every link, the router's ACL; docs/security.md), so the cost of TLS is measured in
the same round, minutes apart at most.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from swarm.cli.launcher import start_zygote, stop_zygote
from swarm.config.scenario import load_scenario
from swarm.transport.security import make_certificates
from swarm.transport.session import use_zenoh_runtime

SWARM = [sys.executable, "-m", "swarm.cli"]
ECHO = r"""
import json, sys, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
s = zenoh.open(c)
pub = s.declare_publisher("bench/pong", congestion_control=zenoh.CongestionControl.BLOCK)
sub = s.declare_subscriber("bench/ping", zenoh.handlers.FifoChannel(64))
print("ready", flush=True)
for sample in sub:
    if sample.payload.to_bytes() == b"stop":
        break
    pub.put(sample.payload.to_bytes())
s.close()
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_router(port: int, secure: list[str] | None = None) -> subprocess.Popen[str]:
    proc = subprocess.Popen([*SWARM, "router", f"--listen=tcp/127.0.0.1:{port}", *(secure or [])],
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    proc.stderr.readline()  # type: ignore[union-attr]
    return proc


def _await_route(pub: Any, sub: Any, timeout: float = 20.0) -> None:
    """Ping until the echo answers, then drop the extra answers.

    The echo's "ready" says its subscription is declared, not that the router has it yet: a
    ping sent before that has no route and is dropped, and a blocking receive would wait for
    its answer forever (it did, in the fourth round of a --repeat run)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pub.put(b"x" * 64)
        time.sleep(0.02)
        if sub.try_recv() is not None:
            time.sleep(0.1)
            while sub.try_recv() is not None:
                pass
            return
    raise SystemExit(f"baseline: the echo process did not answer within {timeout:g} s")


def round_trip_us(port: int, n: int = 2000) -> float:
    import zenoh

    endpoint = f"tcp/127.0.0.1:{port}"
    echo = subprocess.Popen([sys.executable, "-c", ECHO, endpoint], stdout=subprocess.PIPE,
                            text=True)  # fmt: skip
    echo.stdout.readline()  # type: ignore[union-attr]
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    s = zenoh.open(c)
    times = []
    try:
        pub = s.declare_publisher("bench/ping", congestion_control=zenoh.CongestionControl.BLOCK)
        sub = s.declare_subscriber("bench/pong", zenoh.handlers.FifoChannel(64))
        _await_route(pub, sub)
        for i in range(n + 200):
            t0 = time.perf_counter()
            pub.put(b"x" * 64)
            sub.recv()
            if i >= 200:
                times.append(time.perf_counter() - t0)
        pub.put(b"stop")
        echo.wait(10)
    finally:  # an echo that never answered would otherwise outlive the benchmark
        if echo.poll() is None:
            echo.kill()
            echo.wait()
        s.close()
    times.sort()
    return times[len(times) // 2] * 1e6


def memory_kib(pid: int) -> tuple[int, int]:
    """(VmHWM, private) in KiB; private = Private_Clean + Private_Dirty (smaps_rollup), the
    pages this process alone maps (copy-on-write pages still shared with the zygote excluded)."""
    fields = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            fields[key] = value.strip()
    private = 0
    with open(f"/proc/{pid}/smaps_rollup") as f:
        for line in f:
            if line.startswith(("Private_Clean:", "Private_Dirty:")):
                private += int(line.split()[1])
    return int(fields["VmHWM"].split()[0]), private


def cpu_s(pid: int) -> float:
    """utime + stime of a process, in seconds."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_sample(procs: dict[str, list[int]]) -> dict[str, float]:
    out = {}
    for role, pids in procs.items():
        total = 0.0
        for pid in pids:
            with contextlib.suppress(OSError, IndexError):
                total += cpu_s(pid)
        out[role] = total
    return out


DENSE = ["--set", "controller.r_beta=1000.0"]  # every robot senses every obstacle


def bench(n: int, ticks: int, extra: list[str], certs: Path | None = None) -> dict[str, float]:
    port = free_port()
    env = dict(os.environ, SWARM_CONNECT=f"tcp/127.0.0.1:{port}", SWARM_RUN=f"bench{n}",
               OPENBLAS_NUM_THREADS="1")  # fmt: skip
    env.pop("SWARM_SECURE_DIR", None)
    agent_args: list[str] = []
    if certs is not None:  # the secure profile: mTLS, the ACL of this run, ids from certificates
        router = start_router(port, ["--secure", str(certs), f"--run-id=bench{n}",
                                     f"--robots={n}"])  # fmt: skip
        env["SWARM_SECURE_DIR"] = str(certs)
        agent_args = ["--cert=agent-{i}"]
    else:
        router = start_router(port)
    duration = ticks * 0.01
    t0 = time.monotonic()
    world = subprocess.Popen(
        [*SWARM, "world", "paper-fig5", "--robots", str(n), f"--duration={duration}",
         "--no-recorder", "--progress-lines", "--start-timeout=120", *extra],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    others = [subprocess.Popen([*SWARM, "coordinator"], env=env, stderr=subprocess.DEVNULL)]
    # the agents as `swarm run` starts them: forked by the launcher's zygote
    devnull = os.open(os.devnull, os.O_WRONLY)
    zygote = start_zygote([devnull] * n, agent_args, env)
    os.close(devnull)
    agents = zygote.pids
    roles = {"router": [router.pid], "world": [world.pid], "coordinator": [others[0].pid],
             "agents": agents}  # fmt: skip
    first_tick = None
    first_cpu: dict[str, float] = {}
    last_cpu: dict[str, float] = {}
    tick0 = tick1 = 0
    peak, private = 0, 0
    for line in world.stdout:  # type: ignore[union-attr]
        if not line.startswith("@progress"):
            continue
        tick = int(line.split()[1])
        if first_tick is None:
            first_tick = time.monotonic() - t0
            first_cpu, tick0 = cpu_sample(roles), tick
            for pid in agents:  # sample the agents' memory while they run
                try:
                    hwm, own = memory_kib(pid)
                    peak, private = max(peak, hwm), max(private, own)
                except (OSError, KeyError):
                    pass
        elif tick < ticks:  # the final line comes after the end; the agents may be gone
            last_cpu, tick1 = cpu_sample(roles), tick
    err = world.stderr.read()  # type: ignore[union-attr]
    world.wait()
    for pid in agents:
        try:
            hwm, own = memory_kib(pid)
            peak, private = max(peak, hwm), max(private, own)
        except (OSError, KeyError):
            pass
    stop_zygote(zygote)
    for proc in others:
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if world.returncode != 0:
        print(f"  N={n}: world failed: {err.strip().splitlines()[-1:]}", flush=True)
    router.terminate()
    router.wait(10)
    match = re.search(r"(\d+) ticks in ([\d.]+) s \(([\d,]+) ticks/s\)", err)
    rate = float(match.group(3).replace(",", "")) if match else float("nan")
    per_tick = {role: (last_cpu[role] - first_cpu[role]) / (tick1 - tick0) * 1e3
                for role in roles if tick1 > tick0 and role in last_cpu}  # fmt: skip
    return {"n": n, "ticks_per_s": rate, "startup_s": first_tick or float("nan"),
            "peak_rss_mib": peak / 1024, "private_mib": private / 1024,
            "cpu_ms_per_tick": per_tick}  # fmt: skip


TARGETS = {(4, "sparse"): 1000.0, (100, "sparse"): 50.0}  # ticks/s, issue 3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--robots", type=int, nargs="+", default=[4, 16, 64, 100])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--no-full", action="store_true", help="N = 4: --ticks, not all 60,000")
    parser.add_argument("--no-dense", action="store_true", help="skip the every-robot-senses rows")
    parser.add_argument("--repeat", type=int, default=1, metavar="K",
                        help="run every row K times, in K interleaved rounds, and summarise "
                        "each row by its median: this machine's speed drifts by 10-20 %% "
                        "within minutes")  # fmt: skip
    parser.add_argument(
        "--secure",
        action="store_true",
        help="after each sparse row, the same run on the secure profile",
    )
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error(f"--repeat {args.repeat}: expected at least 1 round")
    # The baseline uses the Zenoh runtime settings every node uses (swarm.transport.runtime).
    use_zenoh_runtime()

    def ticks_for(n: int) -> int:  # the large runs are slow: a fifth of the ticks
        return args.ticks if n <= 16 else max(100, args.ticks // 5)

    whole_run = load_scenario("paper-fig5").scenario.n_ticks
    rows: list[tuple[int, str, int, list[str]]] = [
        (n, "sparse", whole_run if n == 4 and not args.no_full else ticks_for(n), [])
        for n in args.robots
    ]
    certs = None
    if args.secure:
        certs = Path(tempfile.mkdtemp(prefix="bench-certs-"))
        make_certificates(certs, max(args.robots))
        rows = [r for row in rows for r in (row, (row[0], "secure", row[2], row[3]))]
    if not args.no_dense:
        rows += [(n, "dense", ticks_for(n), DENSE) for n in (min(args.robots), max(args.robots))]
    rates: dict[tuple[int, str], list[float]] = {(n, case): [] for n, case, _, _ in rows}
    trips: list[float] = []
    for round_ in range(1, args.repeat + 1):
        port = free_port()
        router = start_router(port)
        try:
            trips.append(round_trip_us(port))
        finally:
            router.terminate()
            router.wait(10)
        label = f" (round {round_} of {args.repeat})" if args.repeat > 1 else ""
        print(f"baseline{label}: Zenoh round trip through the router (2 client processes): "
              f"{trips[-1]:.0f} us median; a lockstep tick that nobody senses in is 2 hops = "
              f"1 round trip -> at most {1e6 / trips[-1]:,.0f} ticks/s with zero compute",
              flush=True)  # fmt: skip
        print(f"{'N':>4} {'case':>7} {'ticks':>6} {'ticks/s':>8} {'start-up s':>11} "
              f"{'peak RSS MiB':>13} {'private MiB':>12}", flush=True)  # fmt: skip
        for n, case, ticks, extra in rows:
            r = bench(n, ticks, extra, certs if case == "secure" else None)
            rates[(n, case)].append(r["ticks_per_s"])
            cpu = ", ".join(f"{k} {v:.2f}" for k, v in r["cpu_ms_per_tick"].items())
            print(f"{r['n']:>4} {case:>7} {ticks:>6} {r['ticks_per_s']:>8,.0f} "
                  f"{r['startup_s']:>11.1f} {r['peak_rss_mib']:>13.1f} "
                  f"{r['private_mib']:>12.1f}   CPU ms/tick: {cpu}", flush=True)  # fmt: skip
    if args.repeat > 1:
        print(
            f"\nsummary of {args.repeat} rounds (baseline round trip "
            f"{statistics.median(trips):.0f} us median, {min(trips):.0f}-{max(trips):.0f}):"
        )
        for (n, case), values in rates.items():
            line = (f"{n:>4} {case:>7}  median {statistics.median(values):>7,.0f} ticks/s  "
                    f"(runs: {', '.join(f'{v:,.0f}' for v in values)})")  # fmt: skip
            target = TARGETS.get((n, case))
            if target is not None and (n != 4 or not args.no_full):
                verdict = "met" if statistics.median(values) >= target else "NOT met"
                line += f"  target >= {target:,.0f}: {verdict} by the median"
            print(line, flush=True)
    if certs is not None:
        shutil.rmtree(certs, ignore_errors=True)


if __name__ == "__main__":
    main()
