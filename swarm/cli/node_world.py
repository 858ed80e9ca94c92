"""``swarm world``: physics, movers, sensing, slots and the start barrier (world.node) as its
own process, with progress lines for the launcher."""

from __future__ import annotations

import argparse
import time
from collections import Counter
from dataclasses import replace

from swarm.cli.args import (
    endpoints_from_args,
    environment,
    paced_speed,
    run_from_args,
    scenario_from_args,
)
from swarm.cli.node_output import node_session
from swarm.cli.verbosity import errors_only
from swarm.config.errors import EXIT_FAILED, EXIT_OK, UserError
from swarm.config.run import RunConfig
from swarm.transport.endpoints import CONNECT_TIMEOUT_S
from swarm.transport.loop import Interrupted, drive, limit_to, node_main, subscribe
from swarm.transport.runtime import Runtime, log
from swarm.wire.control import progress_line
from swarm.wire.keys import Keys
from swarm.wire.members import WORLD
from swarm.wire.messages import DATA_KINDS, Command, Out
from world.node import WIRING, RecorderConfirmation, StartBarrier, World


class ReportingWorld(World):
    """The world, printing a progress line for the launcher at most every
    ``PROGRESS_PERIOD_S`` when it asks (``--progress-lines``); it rides on the world's own
    handlers, so no thread is needed."""

    reporting = False

    def on_command(self, message: Command) -> list[Out]:
        out = super().on_command(message)
        if out and self.reporting:
            self.progress(time.monotonic())
        return out

    def on_timer(self, now: float) -> list[Out]:
        out = super().on_timer(now)
        if self.reporting:
            self.progress(now)
        return out


def run_world(
    rt: Runtime, config: RunConfig, start_timeout: float, progress_lines: bool = False
) -> int:
    world = ReportingWorld(rt.keys, config, rt.counters.sent)
    world.reporting = progress_lines
    limit_to(rt, config)
    subscribe(rt, WIRING, None)
    subscribe(rt, WIRING, config)
    rt.watch_members()
    rt.announce()
    n = config.scenario.n_robots
    log(WORLD, f"run {rt.keys.run}: waiting for {n} agents, the coordinator"
        + (" and the recorder" if config.recorder else ""))  # fmt: skip
    drive(rt, StartBarrier(world, start_timeout))
    started = time.monotonic()
    log(
        WORLD, f"all {n + 1 + config.recorder} members up; {config.mode} run of {world.total} ticks"
    )
    rt.publish_all(world.start(time.monotonic()))
    try:
        drive(rt, world)
    except Interrupted:
        # the End went out in on_stop; wait briefly for the recorder to confirm (a second
        # signal stops that wait too)
        drive(rt, RecorderConfirmation(world))
        raise
    wall = time.monotonic() - started
    ticks = world.model.tick
    if progress_lines:
        print(progress_line(ticks, world.model.t), flush=True)
    log(WORLD, f"{ticks} ticks in {wall:.2f} s ({ticks / max(wall, 1e-9):,.0f} ticks/s); "
        + rt.rejected_summary())  # fmt: skip
    gap = world.trace_gap()
    if gap is not None:  # the run itself is whole; its trace is not
        log(WORLD, f"warning: the trace has a gap: {gap}")
    if config.recorder and world.recorder_tally is None and not world.recorder_absent_at_end:
        log(WORLD, "error: the recorder left without confirming the end of the run")
        return EXIT_FAILED
    if world.recorder_tally is not None and gap is None:  # a later recorder counts from its join
        missing = _unrecorded(rt.keys, world.counts, world.recorder_tally.counts)
        if missing and world.router_lost:  # realtime went on without the router
            log(WORLD, f"lost while the router was away: {missing}")
        elif missing:
            log(WORLD, f"the recorder is missing world messages: {missing}")
            return EXIT_FAILED
    if world.failure is not None:
        log(WORLD, f"error: {world.failure}")
        return EXIT_FAILED
    return EXIT_OK


def _unrecorded(keys: Keys, sent: Counter[str], recorded: dict[str, int]) -> str:
    short = {
        k: (n, recorded.get(k, 0))
        for k, n in sent.items()
        if keys.kind_of(k) in DATA_KINDS and recorded.get(k, 0) != n
    }
    return ", ".join(f"{k}: sent {a}, recorded {b}" for k, (a, b) in sorted(short.items()))


def main(args: argparse.Namespace) -> int:
    env = environment()
    loaded = scenario_from_args(args)
    if args.peer_timeout <= 0 or args.start_timeout <= 0:
        raise UserError("--peer-timeout and --start-timeout must be positive")
    lockstep = args.mode == "lockstep"
    if lockstep:
        paced_speed(args.speed, loaded.scenario.sim.dt, args.peer_timeout)
    rate = 1.0 / loaded.scenario.sim.dt
    for name in ("agent_rate", "coordinator_rate"):
        value = getattr(args, name)
        if value is not None and value <= 0:
            raise UserError(f"--{name.replace('_', '-')} must be positive")
    config = RunConfig(
        loaded,
        args.mode,
        1.0 if args.speed is None else args.speed,
        args.agent_rate or rate,
        args.coordinator_rate or rate,
        args.peer_timeout,
        not args.no_recorder,
        paced=lockstep and args.speed is not None,
    )
    net = replace(
        endpoints_from_args(args, env),
        connect_timeout=min(args.start_timeout, CONNECT_TIMEOUT_S),
        identity=WORLD,
    )
    keys = run_from_args(args, env)
    with (
        errors_only(args.quiet),
        Runtime(net, keys, WORLD) as rt,
        node_session(args.verbose, rt, net),
    ):
        return node_main(
            WORLD, lambda: run_world(rt, config, args.start_timeout, args.progress_lines)
        )
