"""``swarm record``: the recorder (swarm.trace.recorder) as its own process."""

from __future__ import annotations

import argparse
import contextlib
import os
import queue
import sys
import threading
from dataclasses import replace
from pathlib import Path

from swarm.cli.args import endpoints_from_args, environment, live_address, run_from_args
from swarm.cli.node_output import node_session
from swarm.cli.verbosity import errors_only
from swarm.config.errors import EXIT_FAILED, EXIT_OK, UserError
from swarm.trace.layout import live_line
from swarm.trace.live import LiveView
from swarm.trace.recorder import WIRING, Recorder, summary
from swarm.trace.writer import TraceWriter, network_metadata
from swarm.transport.endpoints import CONNECT_TIMEOUT_S
from swarm.transport.loop import drive, fetch_config, node_main, subscribe
from swarm.transport.runtime import Runtime, log
from swarm.wire.members import RECORDER
from swarm.wire.messages import INTERRUPTED, Header, Tally


def read_lines(fd: int) -> queue.SimpleQueue[str | None]:
    """The lines on file descriptor ``fd`` (the launcher's node logs), read by a daemon
    thread; None after the last one.

    It reads the raw descriptor, not ``sys.stdin.buffer``: a daemon thread blocked inside a
    buffered reader holds its lock, and an interpreter that exits meanwhile (a full disk's
    one-line error, say) aborts with "could not acquire lock for <_io.BufferedReader>"."""
    lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()

    def pump() -> None:
        pending = b""
        while chunk := os.read(fd, 65536):
            pending += chunk
            *whole, pending = pending.split(b"\n")
            for raw in whole:
                lines.put(raw.decode("utf-8", errors="replace") + "\n")
        if pending:
            lines.put(pending.decode("utf-8", errors="replace"))
        lines.put(None)

    threading.Thread(target=pump, name="node-logs", daemon=True).start()
    return lines


def run_recorder(
    rt: Runtime,
    output: Path | None,
    start_timeout: float,
    log_stdin: bool = False,
    live: LiveView | None = None,
    part: int | None = None,
) -> int:
    rt.watch_members()
    config = fetch_config(rt, start_timeout)
    if live is not None:  # what to open, and how fast the run goes, once the world has said
        pace = config.speed if config.paced else None
        log(RECORDER, live_line(live.url, config.mode == "lockstep", pace))
    path = output or Path(f"runs/{config.scenario.meta.name}.mcap")
    extra = {"mode": config.mode, "speed": repr(config.speed), **network_metadata(config.loaded)}
    try:
        writer = TraceWriter(path, rt.keys, config.loaded, "swarm record", extra, live=live)
    except OSError as exc:
        raise UserError(f"{path}: {exc.strerror or exc}") from None
    with writer:
        logs = read_lines(sys.stdin.fileno()) if log_stdin else None
        recorder = Recorder(rt.keys, config, writer, logs=logs, part=part)
        # Subscribed only now, just before its token goes out (the world starts on it): in a
        # run under way, what arrived meanwhile would wait and come after newer messages.
        subscribe(rt, WIRING, None)
        rt.announce()
        started = f"recording run {rt.keys.run} to {path}"
        log(RECORDER, started)
        recorder.note(RECORDER, started)
        try:
            drive(rt, recorder)
        except OSError as exc:  # a full disk: one line, status 2; the file keeps its flushes
            raise UserError(f"{path}: {exc.strerror or exc}") from None
        finally:
            # What goes into the trace after the run: none of it may raise over the reason
            # the run ended (a full disk fails every write from here on, so each is tried).
            with contextlib.suppress(OSError):
                # The other nodes' stop lines come after the handshake: wait for the
                # launcher's end of input (it closes it once every other node has exited).
                # A recorder stopped while the run goes on has no handshake: it writes what
                # came and goes, so that the launcher's restart is not 15 s late.
                ended = recorder.end is not None
                recorder.drain_logs(wait_s=config.peer_timeout + 5.0 if ended else 0.0)
            if rt.counters.rejected:  # what it refused to record, in the trace it writes
                header = Header(0, 0.0, RECORDER, rt.clock())
                rejected = rt.counters.rejected_by_reason()
                with contextlib.suppress(OSError):
                    writer.write(rt.keys.tally(RECORDER), Tally(header, {}, rejected))
            last_line = summary(writer.counts, rt.keys) + f"; {rt.rejected_summary()}"
            if lost := recorder.lost_with_router():
                last_line += f"; {lost} messages lost while the router was away"
            log(RECORDER, last_line)
            with contextlib.suppress(OSError):
                recorder.note(RECORDER, last_line)
    end, lacking = recorder.end, recorder.shortfall()
    complete = end is not None and end.ok and not lacking
    # A run the world stopped because it was asked to, recorded without a gap, is a
    # success of the recorder: its trace holds every tick up to the stop.
    stopped = end is not None and not end.ok and end.reason == INTERRUPTED and not lacking
    note = "" if complete else " (incomplete run)"
    if stopped and end is not None:
        note = f" (stopped at tick {end.ticks})"
    if recorder.continuation is not None:  # what it holds is the run from where it joined
        joined_part, joined_tick = recorder.continuation
        note += f" (part {joined_part} of the run, from tick {joined_tick})"
    log(RECORDER, f"trace: {path}{note}")
    return EXIT_OK if complete or stopped else EXIT_FAILED


def main(args: argparse.Namespace) -> int:
    env = environment()
    net = replace(
        endpoints_from_args(args, env),
        connect_timeout=min(args.start_timeout, CONNECT_TIMEOUT_S),
        identity=RECORDER,
    )
    keys = run_from_args(args, env)
    output = Path(args.output) if args.output else None
    if args.part is not None and args.part < 2:
        raise UserError("--part: 2 or more (part 1 is the file of a recorder that saw the start)")
    # The viewer's server is up before the recorder joins, so before the run's first tick.
    live = LiveView(*live_address(args.live), name=f"swarm {keys.run}") if args.live else None
    try:
        # An observer: Zenoh's thread only queues what arrives, so a slow disk or a busy
        # recorder never pushes back on what the router forwards to the control loop.
        with (
            errors_only(args.quiet),
            Runtime(net, keys, RECORDER, handle_on_zenoh_thread=False) as rt,
            node_session(args.verbose, rt, net),
        ):
            return node_main(
                RECORDER,
                lambda: run_recorder(
                    rt, output, args.start_timeout, args.log_stdin, live, args.part
                ),
            )
    finally:
        if live is not None:
            live.close()
