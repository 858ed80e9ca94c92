"""``swarm record``: the recorder (swarm.trace.recorder) as its own process."""

from __future__ import annotations

import argparse
import contextlib
from dataclasses import replace
from pathlib import Path

from swarm.cli.args import endpoints_from_args, environment, run_from_args
from swarm.config.errors import EXIT_FAILED, EXIT_OK, UserError
from swarm.trace.recorder import WIRING, Recorder, summary
from swarm.trace.writer import TraceWriter, network_metadata
from swarm.transport.endpoints import CONNECT_TIMEOUT_S
from swarm.transport.loop import drive, fetch_config, node_main, subscribe
from swarm.transport.runtime import Runtime, log
from swarm.wire.members import RECORDER
from swarm.wire.messages import Header, Tally


def run_recorder(rt: Runtime, output: Path | None, start_timeout: float) -> int:
    subscribe(rt, WIRING, None)
    rt.watch_members()
    config = fetch_config(rt, start_timeout)
    path = output or Path(f"runs/{config.scenario.meta.name}.mcap")
    extra = {"mode": config.mode, "speed": repr(config.speed), **network_metadata(config.loaded)}
    try:
        writer = TraceWriter(path, rt.keys, config.loaded, "swarm record", extra)
    except OSError as exc:
        raise UserError(f"{path}: {exc.strerror or exc}") from None
    with writer:
        recorder = Recorder(rt.keys, config, writer)
        rt.announce()
        log(RECORDER, f"recording run {rt.keys.run} to {path}")
        try:
            drive(rt, recorder)
        except OSError as exc:  # a full disk: one line, status 2; the file keeps its flushes
            raise UserError(f"{path}: {exc.strerror or exc}") from None
        finally:
            if rt.counters.rejected:  # what it refused to record, in the trace it writes
                header = Header(0, 0.0, RECORDER, rt.clock())
                rejected = rt.counters.rejected_by_reason()
                with contextlib.suppress(OSError):  # a full disk: nothing more goes in
                    writer.write(rt.keys.tally(RECORDER), Tally(header, {}, rejected))
            log(RECORDER, summary(writer.counts, rt.keys) + f"; {rt.rejected_summary()}")
    complete = recorder.end is not None and recorder.end.ok and not recorder.shortfall()
    log(RECORDER, f"trace: {path}" + ("" if complete else " (incomplete run)"))
    return EXIT_OK if complete else EXIT_FAILED


def main(args: argparse.Namespace) -> int:
    env = environment()
    net = replace(
        endpoints_from_args(args, env), connect_timeout=min(args.start_timeout, CONNECT_TIMEOUT_S)
    )
    keys = run_from_args(args, env)
    output = Path(args.output) if args.output else None
    with Runtime(net, keys, RECORDER) as rt:
        return node_main(RECORDER, lambda: run_recorder(rt, output, args.start_timeout))
