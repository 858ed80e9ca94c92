"""Trace writing cost: prints figures next to baselines measured in the same run; asserts nothing.

    python bench/bench_trace.py [--ticks4 N] [--ticks100 N] [--repeat R]

- baseline: the reference loop alone (``swarm.sim.reference.simulate``), no trace, at N = 4
  (paper-fig5, by default its whole 60,000 ticks) and N = 100 (paper-fig5 scaled with
  --robots); then the same loop writing the same trace three ways: a tick at a time in the
  loop (``write_reference_tick``, what ``swarm simulate`` did before its writer process),
  in blocks in the loop (``BlockWriter``), and as ``swarm simulate`` writes it
  (``reference_trace``: blocks handed to a writer process, its start-up included; a run
  under ``record.PROCESS_ROBOT_TICKS`` robot-ticks writes its blocks in the loop); besides
  each loop's CPU per tick, and the writer process's (``RUSAGE_CHILDREN``);
- zstd at levels 3 (the ``mcap`` package's) and 1 (the trace's) on the chunks of a trace;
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
import os
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import zstandard
from mcap.writer import CompressionType, Writer

from swarm.channel.model import rk_omitted
from swarm.config.run import RunConfig
from swarm.config.scenario import load_scenario
from swarm.sim.record import BLOCK_TICKS, reference_trace
from swarm.sim.reference import simulate
from swarm.sim.tracing import (
    BlockWriter,
    TickBlock,
    scene_every,
    tick_messages,
    write_reference_tick,
)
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


TRACES = {
    "none": "loop, no trace (baseline)",
    "tick": "trace a tick at a time, in the loop",
    "block": "trace in blocks, in the loop",
    "process": "trace in blocks, writer process",
}


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def loop_rate(robots: int, ticks: int, trace: str) -> tuple[float, float, float]:
    """Ticks/s of the reference loop with ``trace`` (a key of TRACES), and this process's
    and its children's CPU us per tick."""
    dt = load_scenario("paper-fig5").scenario.sim.dt
    loaded = load_scenario("paper-fig5", robots=robots, duration=ticks * dt)
    scenario = loaded.scenario
    assert scenario.n_ticks == ticks
    every, omit = scene_every(scenario), rk_omitted("lockstep", scenario)
    path = Path(tempfile.mkdtemp()) / "t.mcap"
    started, cpu, children = time.perf_counter(), time.process_time(), _children_cpu_s()
    if trace == "none":
        for _record in simulate(scenario):
            pass
    elif trace == "process":
        reference_trace(loaded, path, "bench")
    else:
        with TraceWriter(path, Keys("bench"), loaded, producer="bench") as writer:
            if trace == "tick":
                for record in simulate(scenario):
                    write_reference_tick(writer, record, scenario, every, omit)
            else:
                blocks = BlockWriter(writer, scenario, every, omit)
                records, stamps = [], []
                for record in simulate(scenario):
                    records.append(record)
                    stamps.append(time.time_ns())
                    if len(records) == BLOCK_TICKS:
                        blocks.write(TickBlock.of(records, stamps))
                        records, stamps = [], []
                if records:
                    blocks.write(TickBlock.of(records, stamps))
    rate = ticks / (time.perf_counter() - started)
    own = (time.process_time() - cpu) / ticks * 1e6
    child = (_children_cpu_s() - children) / ticks * 1e6
    path.unlink(missing_ok=True)
    return rate, own, child


def zstd_us(robots: int, ticks: int) -> dict[int, tuple[float, float]]:
    """us per tick and compression ratio of zstd levels 3 and 1 on a trace's chunks."""
    loaded = load_scenario("paper-fig5", robots=robots)
    scenario = loaded.scenario
    chunks: list[bytes] = []

    class Keep:
        def compress(self, raw: bytes) -> bytes:
            chunks.append(raw)
            return b""

    path = Path(tempfile.mkdtemp()) / "z.mcap"
    with TraceWriter(path, Keys("bench"), loaded, producer="bench") as writer:
        writer._writer._compressor = Keep()  # type: ignore[assignment]
        blocks = BlockWriter(writer, scenario, scene_every(scenario), True)
        records = list(simulate(scenario, n_ticks=ticks))
        blocks.write(TickBlock.of(records, [0] * ticks))
    path.unlink(missing_ok=True)
    total, out = sum(map(len, chunks)), {}
    for level in (3, 1):
        compressor = zstandard.ZstdCompressor(level=level)
        started = time.process_time()
        size = sum(len(compressor.compress(chunk)) for chunk in chunks)
        out[level] = ((time.process_time() - started) / ticks * 1e6, total / size)
    return out


class _NoSummary(Recorder):
    def _lockstep_summary(self, message: object) -> None:
        return None


def recorder_messages_per_tick(ticks: int) -> float:
    scenario = load_scenario("paper-fig5").scenario
    omit = rk_omitted("lockstep", scenario)
    keys = Keys("bench")
    total = sum(len(tick_messages(keys, r, 0, omit)) for r in simulate(scenario, n_ticks=ticks))
    return total / ticks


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
    parser.add_argument("--ticks4", type=int, default=60_000)
    parser.add_argument("--ticks100", type=int, default=3_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    print(f"load average at the start: {os.getloadavg()[0]:.1f}")

    print("writer, us per message (best of 3):")
    for kind in ("mcap", "McapWriter", "foxglove-sdk"):
        print(f"  {kind:<14} {best(lambda k=kind: writer_us(k), 3):6.2f}")

    for robots in (4, 100):
        for level, (us, ratio) in zstd_us(robots, 2_000 if robots == 4 else 300).items():
            print(f"zstd level {level}, N = {robots:>3}: {us:6.1f} us/tick, ratio {ratio:.2f}")

    for robots, ticks in ((4, args.ticks4), (100, args.ticks100)):
        rates = {trace: (0.0, 0.0, 0.0) for trace in TRACES}
        for _ in range(args.repeat):  # interleaved rounds
            for trace in TRACES:
                rates[trace] = max(rates[trace], loop_rate(robots, ticks, trace))
        none = rates["none"][0]
        print(f"N = {robots:>3}, {ticks} ticks, ticks/s (best of {args.repeat}; CPU us/tick "
              f"of the loop's process, + the writer process):")  # fmt: skip
        for trace, label in TRACES.items():
            rate, own, child = rates[trace]
            extra = "" if trace == "none" else f"  (+{1e6 / rate - 1e6 / none:.1f} us/tick)"
            cpu = f"cpu {own:6.1f}" + (f" + {child:6.1f}" if trace == "process" else "")
            print(f"  {label:<36} {rate:9,.0f}  {cpu}{extra}")
        load = os.getloadavg()[0]
        print(f"  (load average {load:.1f})")

    with_s = min(recorder_us(5000, True) for _ in range(args.repeat))
    without = min(recorder_us(5000, False) for _ in range(args.repeat))
    per_tick = recorder_messages_per_tick(5000)
    print(f"lockstep recorder logic, N = 4, us per tick (best of 3; {per_tick:.2f} messages "
          "per tick):")  # fmt: skip
    print(f"  without summary (baseline)       {without:7.1f}  ({without / per_tick:.2f} us/msg)")
    print(f"  with summary and poses           {with_s:7.1f}  ({with_s / per_tick:.2f} us/msg)"
          f"  (+{with_s - without:.1f})")  # fmt: skip


if __name__ == "__main__":
    main()
