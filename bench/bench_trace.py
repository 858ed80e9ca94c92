"""Trace writing cost: prints figures next to baselines measured in the same run; asserts nothing.

    python bench/bench_trace.py [--ticks4 N] [--ticks100 N]

- baseline: the reference loop alone (``swarm.sim.reference.simulate``), no trace, at N = 4
  (paper-fig5) and N = 100 (paper-fig5 scaled with --robots); then the same loop writing the
  trace as ``swarm simulate`` does (``write_reference_tick``: wire channels, summary, robot
  poses, scene), and that trace without the per-tick summary and poses;
- the writers, us per message (100-byte payloads, 7 channels, zstd chunks): the ``mcap``
  package's ``Writer``, this project's ``McapWriter`` (what the trace uses), and foxglove-sdk's
  Rust writer (``foxglove.open_mcap``; no publish time or sequence of our own: see
  swarm/trace/mcap_writer.py);
- the lockstep recorder's logic (``Recorder.on_data``) over every message of a reference run,
  us per tick, with and without its per-tick summary.

Ticks/s are best of ``--repeat`` interleaved rounds: the machine is shared and its speed drifts.
"""

from __future__ import annotations

import argparse
import io
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from mcap.writer import CompressionType, Writer

from swarm.channel.model import rk_omitted
from swarm.config.run import RunConfig
from swarm.config.scenario import load_scenario
from swarm.sim import tracing
from swarm.sim.reference import simulate
from swarm.sim.tracing import scene_every, tick_messages, write_reference_tick
from swarm.trace.mcap_writer import McapWriter
from swarm.trace.recorder import Recorder
from swarm.trace.writer import TraceWriter
from swarm.transport.events import Inbound
from swarm.wire.keys import Keys
from swarm.wire.messages import encode

MESSAGES = 200_000


def best(fn: Callable[[], float], repeat: int) -> float:
    return min(fn() for _ in range(repeat))


def writer_us(kind: str) -> float:
    payload = bytes(100)
    buffer = io.BytesIO()
    if kind == "foxglove-sdk":
        import foxglove

        context = foxglove.Context()
        path = Path(tempfile.mkdtemp()) / "fx.mcap"
        sink = foxglove.open_mcap(path, allow_overwrite=True, context=context)
        chans = [context._create_channel(f"/c{k}", message_encoding="msgpack", schema=None,
                                         metadata={}) for k in range(7)]  # fmt: skip
        started = time.perf_counter()
        for i in range(MESSAGES):
            chans[i % 7].log(payload, log_time=i)
        sink.close()
        return (time.perf_counter() - started) / MESSAGES * 1e6
    if kind == "mcap":
        writer = Writer(buffer, compression=CompressionType.ZSTD)
        writer.start()
        ids = [writer.register_channel(f"/c{k}", "msgpack", 0) for k in range(7)]
    else:
        writer = McapWriter(buffer, "", "bench")  # type: ignore[assignment]
        ids = [writer.register_channel(f"/c{k}", "msgpack", 0) for k in range(7)]
    started = time.perf_counter()
    for i in range(MESSAGES):
        writer.add_message(ids[i % 7], log_time=i, data=payload, publish_time=i, sequence=i)
    writer.finish()
    return (time.perf_counter() - started) / MESSAGES * 1e6


def loop_rate(robots: int, ticks: int, trace: str) -> float:
    """Ticks/s of the reference loop; trace: none, full, or wire (no summary and poses)."""
    loaded = load_scenario("paper-fig5", robots=robots)
    scenario = loaded.scenario
    every, omit = scene_every(scenario), rk_omitted("lockstep", scenario)
    path = Path(tempfile.mkdtemp()) / "t.mcap"
    started = time.perf_counter()
    if trace == "none":
        for _record in simulate(scenario, n_ticks=ticks):
            pass
    else:
        original = tracing.tick_summary, tracing.robot_poses
        if trace == "wire":
            tracing.tick_summary = lambda *_: {}  # type: ignore[assignment]
            tracing.robot_poses = lambda *_: {}  # type: ignore[assignment]
        try:
            with TraceWriter(path, Keys("bench"), loaded, producer="bench") as writer:
                for record in simulate(scenario, n_ticks=ticks):
                    write_reference_tick(writer, record, scenario, every, omit)
        finally:
            tracing.tick_summary, tracing.robot_poses = original
    rate = ticks / (time.perf_counter() - started)
    path.unlink(missing_ok=True)
    return rate


class _NoSummary(Recorder):
    def _lockstep_summary(self, message: object) -> None:
        return None


def recorder_us(ticks: int, summaries: bool) -> float:
    """us per tick of the lockstep recorder's logic over a reference run's messages."""
    loaded = load_scenario("paper-fig5")
    scenario = loaded.scenario
    keys = Keys("bench")
    config = RunConfig(loaded, "lockstep", 1.0, 10.0, 10.0, 10.0, True)
    omit = rk_omitted("lockstep", scenario)
    events = [
        Inbound(key, message, encode(message), time.time_ns())
        for record in simulate(scenario, n_ticks=ticks)
        for key, message in tick_messages(keys, record, time.time_ns(), omit)
    ]
    path = Path(tempfile.mkdtemp()) / "r.mcap"
    with TraceWriter(path, keys, loaded, producer="bench") as writer:
        recorder = (Recorder if summaries else _NoSummary)(keys, config, writer)
        started = time.perf_counter()
        for event in events:
            recorder.on_data(event)
        elapsed = time.perf_counter() - started
    path.unlink(missing_ok=True)
    return elapsed / ticks * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks4", type=int, default=20_000)
    parser.add_argument("--ticks100", type=int, default=1_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    print("writer, us per message (best of 3):")
    for kind in ("mcap", "McapWriter", "foxglove-sdk"):
        print(f"  {kind:<14} {best(lambda k=kind: writer_us(k), 3):6.2f}")

    for robots, ticks in ((4, args.ticks4), (100, args.ticks100)):
        rates: dict[str, float] = {"none": 0.0, "wire": 0.0, "full": 0.0}
        for _ in range(args.repeat):  # interleaved rounds
            for trace in rates:
                rates[trace] = max(rates[trace], loop_rate(robots, ticks, trace))
        none, wire, full = rates["none"], rates["wire"], rates["full"]
        print(f"N = {robots:>3}, {ticks} ticks, ticks/s (best of {args.repeat}):")
        cost_wire, cost_full = 1e6 / wire - 1e6 / none, 1e6 / full - 1e6 / none
        print(f"  loop, no trace (baseline)        {none:9,.0f}")
        print(f"  trace, wire + scene only         {wire:9,.0f}  (+{cost_wire:.1f} us/tick)")
        print(f"  trace, + summary and poses       {full:9,.0f}  (+{cost_full:.1f} us/tick)")

    with_s = min(recorder_us(5000, True) for _ in range(args.repeat))
    without = min(recorder_us(5000, False) for _ in range(args.repeat))
    print("lockstep recorder logic, N = 4, us per tick (best of 3):")
    print(f"  without summary (baseline)       {without:7.1f}")
    print(f"  with summary and poses           {with_s:7.1f}  (+{with_s - without:.1f})")


if __name__ == "__main__":
    main()
