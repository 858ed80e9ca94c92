"""``swarm run``: router, world, coordinator, N agents and the recorder as OS processes.

Each node is a ``python -m swarm.cli`` subprocess in its own session (process group), so a
Ctrl-C in the terminal reaches only the launcher, which then stops the run in order: it sends
SIGINT to the world, whose end-of-run handshake lets the recorder close a valid trace, and
only then stops whatever is left (SIGTERM, then SIGKILL). On Linux each node also gets
SIGTERM if the launcher itself dies (``PR_SET_PDEATHSIG``), so no node outlives it.

One thread multiplexes every node's output: lines are prefixed with the node's name, and the
world's ``@progress`` lines drive the progress bar (sim time and ticks/s). Every other node's
lines also go to the recorder's stdin (``swarm record --log-stdin``: ``<wall ns> <node>
<text>``), which writes them to the trace's ``/log`` channel; the launcher closes that input
once every node but the router and the recorder has closed its output.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import gc
import os
import selectors
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from tqdm import tqdm

import swarm.cli.node_agent  # noqa: F401  (the zygote's children run it: imported before fork)
from swarm.analysis.information import age_of_information
from swarm.analysis.metrics import analyze
from swarm.analysis.netstats import realtime_stats
from swarm.analysis.plots import PlotStyle, write_plots
from swarm.analysis.summary import extra_lines, summary_lines
from swarm.cli.args import (
    check_video_path,
    node_argv,
    paced_speed,
    run_id_from_args,
    scenario_argv,
    scenario_from_args,
)
from swarm.cli.main import main as cli_main
from swarm.cli.video import film, video_line
from swarm.config.errors import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, UserError
from swarm.trace.reader import read_run
from swarm.transport.endpoints import (
    ENV_CONNECT,
    ENV_LOWLATENCY,
    ENV_ROUTER_TIMEOUT,
    ENV_RUN,
    ENV_SECURE_DIR,
)
from swarm.transport.security import check_certificates, make_certificates, members
from swarm.wire.control import parse_progress

ROUTER_READY_S = 15.0  # wall seconds for the router to listen
STOP_GRACE_S = 10.0  # after SIGINT to the world, how long the run may take to end cleanly
RESTART_DELAY_S = 0.5  # a dead node is restarted this long after its exit was seen
KILL_GRACE_S = 5.0  # after SIGTERM, how long before SIGKILL
PR_SET_PDEATHSIG = 1
ROUTER_READY_LINE = "router listening on"
ALLOWED = " is authorized to "  # the ACL's TRACE line of an allowed message (docs/security.md)
TAIL_LINES = 20  # with --quiet, a failed node's last log lines are shown when it exits
ROUTER_RESTARTS = 3  # how often a run's router is restarted after dying (then the nodes fail)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _gone(pid: int) -> bool:
    """Whether a process that is not the launcher's child has ended (or is a zombie)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return True


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Node:
    name: str
    argv: list[str]
    proc: subprocess.Popen[bytes] | None = None
    buffer: bytes = b""
    status: int | None = None
    eof: bool = False  # its output is closed
    forked_pid: int = 0  # an agent forked by the zygote: no Popen, the zygote reports its exit
    replaced: bool = False  # it died and the launcher started another in its place
    # Started in place of one that died: its argv is the one that already ran, so its exit
    # on "bad input" (a router gone, so no session) is the run's failure, not the user's.
    restart: bool = False
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=TAIL_LINES))  # --quiet hid

    @property
    def pid(self) -> int:
        if self.proc is None:
            return self.forked_pid
        return self.proc.pid


@dataclass
class Launch:
    nodes: list[Node] = field(default_factory=list)
    selector: selectors.DefaultSelector = field(default_factory=selectors.DefaultSelector)
    bar: tqdm | None = None
    progress_lines: bool = False
    log_sink: IO[bytes] | None = None  # the recorder's stdin: the nodes' log lines
    early_logs: list[bytes] | None = field(default_factory=list)  # before the recorder starts
    last_progress: float = 0.0
    last_tick: int = 0
    started: float = 0.0
    total_ticks: int = 0
    dt: float = 0.01
    router_ready: bool = False
    first_tick: int = 0
    zygote: Zygote | None = None
    quiet: bool = False  # only errors: a node's lines only if it fails
    zygote_eof: bool = False  # its control pipe is closed: no more exit reports will come
    zygote_reported: bool = False
    router_env: dict[str, str] | None = None  # the router's environment, for its restarts
    router_restarts: int = 0

    def start(self, node: Node, env: dict[str, str], log_sink: bool = False) -> None:
        """``log_sink``: this node reads the others' log lines on its stdin (the recorder)."""
        node.proc = subprocess.Popen(
            node.argv,
            stdin=subprocess.PIPE if log_sink else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
            preexec_fn=_die_with_parent if sys.platform == "linux" else None,
        )
        os.set_blocking(node.proc.stdout.fileno(), False)  # type: ignore[union-attr]
        self.selector.register(node.proc.stdout, selectors.EVENT_READ, node)  # type: ignore[arg-type]
        self.nodes.append(node)
        if log_sink:
            self.log_sink = node.proc.stdin
            for line in self.early_logs or ():
                self._log(line)
            self.early_logs = None

    def start_agents(self, n: int, agent_args: list[str], env: dict[str, str]) -> None:
        """N agent processes forked by one zygote; each agent's output has its own pipe."""
        pipes = [os.pipe() for _ in range(n)]
        self.zygote = start_zygote([w for _, w in pipes], agent_args, env)
        for i, ((r, w), pid) in enumerate(zip(pipes, self.zygote.pids, strict=True)):
            os.close(w)
            os.set_blocking(r, False)
            node = Node(f"agent#{i}", ["swarm", "agent", *agent_args], forked_pid=pid)
            reader = os.fdopen(r, "rb", buffering=0)
            self.selector.register(reader, selectors.EVENT_READ, node)
            self.nodes.append(node)
        self.selector.register(self.zygote.proc.stdout, selectors.EVENT_READ, ZYGOTE)  # type: ignore[arg-type]

    def _zygote_line(self, line: str) -> None:
        match line.split():
            case ["exit", pid, status]:
                for node in self.nodes:
                    if node.proc is None and node.forked_pid == int(pid):
                        node.status = int(status)

    def say(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr, flush=True)

    def _line(self, node: Node, line: str) -> None:
        progress = parse_progress(line) if node.name == "world" else None
        if progress is not None:
            self._progress(*progress)
            return
        if node.name == "router" and line.startswith(ROUTER_READY_LINE):
            self.router_ready = True
        if node.name == "router" and ALLOWED in line:  # --log-denials: the denials only
            return
        if self.quiet:
            node.tail.append(line)
        else:
            self.say(f"[{node.name}] {line}")
        if node.name != "recorder":
            entry = f"{time.time_ns()} {node.name} {line}\n".encode()
            if self.early_logs is not None:
                self.early_logs.append(entry)
            self._log(entry)

    def _log(self, entry: bytes) -> None:
        if self.log_sink is not None:
            try:
                self.log_sink.write(entry)
                self.log_sink.flush()
            except (BrokenPipeError, ValueError):  # the recorder has gone
                self.log_sink = None

    def end_logs(self, force: bool = False) -> None:
        """Close the recorder's log input once every other node's output is closed."""
        others = [n for n in self.nodes if n.name not in ("router", "recorder")]
        if self.log_sink is not None and (force or all(n.eof for n in others)):
            with contextlib.suppress(OSError):
                self.log_sink.close()
            self.log_sink = None

    def info(self, text: str) -> None:
        """A line about the run, which --quiet leaves out."""
        if not self.quiet:
            self.say(text)

    def _progress(self, tick: int, t: float) -> None:
        if self.started == 0.0:
            self.started, self.last_progress = time.monotonic(), time.monotonic()
            self.first_tick = tick
        if self.bar is not None:
            self.bar.update(tick - self.last_tick)
            self.bar.set_postfix_str(f"t={t:.1f} s", refresh=False)
        elif self.progress_lines and time.monotonic() - self.last_progress > 2.0:
            self.last_progress = time.monotonic()
            wall = max(time.monotonic() - self.started, 1e-9)
            self.say(
                f"progress: tick {tick}/{self.total_ticks}, t = {t:.1f} s sim, "
                f"{(tick - self.first_tick) / wall:,.0f} ticks/s"
            )
        self.last_tick = tick

    def pump(self, timeout: float) -> None:
        """Forward whatever output is ready; reap nodes that exited."""
        for key, _ in self.selector.select(timeout):
            if key.data is ZYGOTE:
                line = key.fileobj.readline()  # type: ignore[union-attr]
                if not line:
                    self.selector.unregister(key.fileobj)
                    self.zygote_eof = True
                else:
                    self._zygote_line(line.decode())
                continue
            node: Node = key.data
            try:
                chunk = os.read(key.fd, 65536)
            except BlockingIOError:
                continue
            if not chunk:
                self.selector.unregister(key.fileobj)
                if node.buffer:
                    self._line(node, node.buffer.decode(errors="replace"))
                    node.buffer = b""
                node.eof = True
                self.end_logs()
                continue
            lines = (node.buffer + chunk).split(b"\n")
            node.buffer = lines.pop()
            for raw in lines:
                self._line(node, raw.decode(errors="replace").rstrip("\r"))
        for node in self.nodes:
            if node.status is None and node.proc is not None:
                node.status = node.proc.poll()
        if self.zygote_eof:
            self._orphans()

    def _orphans(self) -> None:
        """The zygote is gone (it reports its agents' exits, the launcher cannot wait for
        them): an agent it did not report is watched by its pid. Killed with -9, the zygote
        takes its agents along (PR_SET_PDEATHSIG), and this is how the run learns it."""
        orphans = [n for n in self.nodes if n.proc is None and n.status is None]
        zygote = self.zygote
        if not orphans or zygote is None:
            return
        if not self.zygote_reported:
            self.zygote_reported = True
            code = zygote.proc.wait()
            self.say(f"swarm run: the agent zygote (pid {zygote.proc.pid}) exited with status "
                     f"{code} before {len(orphans)} of its agents; they end with it")  # fmt: skip
        for node in orphans:
            if _gone(node.pid):
                node.status = EXIT_FAILED

    def alive(self, names: set[str] | None = None) -> list[Node]:
        return [n for n in self.nodes if n.status is None and (names is None or n.name in names)]

    def signal_all(self, signum: int, nodes: list[Node]) -> None:
        for node in nodes:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(node.pid, signum)  # the node's own group: it and anything it spawned

    def wait(self, nodes_left: Callable[[], object], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while nodes_left() and time.monotonic() < deadline:
            self.pump(0.1)
        return not nodes_left()


# -- the agent zygote -------------------------------------------------------------------------
#
# Starting 100 interpreters that each import numpy, pydantic and zenoh costs 0.3-0.5 CPU-s
# apiece, i.e. most of a minute on 2 cores. The zygote imports them once and forks the agents;
# each child is still its own OS process (own session, own process group, own Zenoh session)
# and shares the imported pages copy-on-write. Importing zenoh before fork is safe (measured:
# children open sessions and publish); only a session opened before fork would hang a child,
# and the zygote never opens one.

ZYGOTE = object()  # selector tag of the zygote's control pipe
ZYGOTE_READY_S = 60.0  # wall seconds for the zygote to import and fork every agent


@dataclass
class Zygote:
    proc: subprocess.Popen[bytes]
    pids: list[int]


def start_zygote(outputs: list[int], agent_args: list[str], env: dict[str, str]) -> Zygote:
    """Fork ``len(outputs)`` ``swarm agent`` processes; child i writes to fd ``outputs[i]``.

    The zygote prints ``pid I PID`` per child, then ``exit PID STATUS`` as each one ends.
    """
    fds = sorted(set(outputs))
    argv = [sys.executable, "-m", "swarm.cli.launcher", "zygote", ",".join(map(str, outputs)),
            *agent_args]  # fmt: skip
    proc = subprocess.Popen(
        argv,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        env=env,
        pass_fds=fds,
        start_new_session=True,
        preexec_fn=_die_with_parent if sys.platform == "linux" else None,
    )
    pids: list[int] = []
    deadline = time.monotonic() + ZYGOTE_READY_S
    while len(pids) < len(outputs) and time.monotonic() < deadline:
        line = proc.stdout.readline().decode()  # type: ignore[union-attr]
        if not line:
            break
        if line.startswith("pid "):
            pids.append(int(line.split()[2]))
    if len(pids) < len(outputs):
        proc.kill()
        proc.wait()
        raise UserError(f"the agent zygote forked {len(pids)} of {len(outputs)} agents")
    return Zygote(proc, pids)


def stop_zygote(zygote: Zygote) -> None:
    """The zygote exits once its children have; kill it if it is still there."""
    try:
        zygote.proc.wait(KILL_GRACE_S)
    except subprocess.TimeoutExpired:
        zygote.proc.kill()
        zygote.proc.wait()


def zygote_main(outputs: list[int], agent_args: list[str]) -> int:
    # What a child needs is imported at the top of this module, once, before any fork and
    # before any Zenoh session: numpy and zenoh come with swarm.cli.node_agent.
    # The imported modules live for the whole run: out of the collector's sight, its passes
    # stay short, and the children do not copy the pages the collector would write to.
    gc.freeze()
    children: dict[int, int] = {}
    for i, fd in enumerate(outputs):
        pid = os.fork()
        if pid == 0:  # the agent: its own session, output on its own pipe
            status = EXIT_FAILED
            try:
                os.setsid()
                _die_with_parent()
                os.dup2(fd, 1)
                os.dup2(fd, 2)
                for other in set(outputs):
                    os.close(other)
                # "{i}" is the child's index: the secure profile's --cert=agent-{i}
                status = cli_main(["agent", *(a.replace("{i}", str(i)) for a in agent_args)])
            finally:
                with contextlib.suppress(Exception):
                    sys.stdout.flush()
                    sys.stderr.flush()
                os._exit(status)
        children[pid] = i
        print(f"pid {i} {pid}", flush=True)
    for fd in set(outputs):
        os.close(fd)
    while children:
        try:
            pid, wstatus = os.wait()
        except ChildProcessError:
            break
        children.pop(pid, None)
        print(f"exit {pid} {os.waitstatus_to_exitcode(wstatus)}", flush=True)
    return EXIT_OK


def secure_directory(given: str | None, n: int, router: bool) -> tuple[str | None, bool]:
    """The certificate directory of a ``--secure`` run and whether it was made for the run:
    DIR, each member's files checked first (a bad one is a one-line error before any process
    starts), or a new temporary directory with a development CA (docs/security.md)."""
    if given is None:
        return None, False
    if given:
        for member in members(n):
            if member != "router" or router:
                try:
                    check_certificates(given, member)
                except ValueError as exc:
                    raise UserError(f"--secure: {exc}") from None
        return given, False
    made = tempfile.mkdtemp(prefix="swarm-certs-")
    make_certificates(made, n)
    return made, True


def main(args: argparse.Namespace) -> int:
    # Checked here so a bad flag fails before any process starts; the world applies the same
    # flags and serves the result to every node inside world/config.
    check_video_path(args)
    loaded = scenario_from_args(args)
    scenario = loaded.scenario
    run_id = run_id_from_args(args, loaded)
    if args.mode == "lockstep":
        paced_speed(args.speed, scenario.sim.dt, args.peer_timeout)
    if args.max_restarts < 0:
        raise UserError(f"--max-restarts {args.max_restarts}: expected 0 or more")
    output = Path(args.output or f"runs/{scenario.meta.name}.mcap")
    _check_writable(output)
    n = scenario.n_robots
    endpoint = args.connect or args.listen or f"tcp/127.0.0.1:{free_port()}"

    if args.log_denials and args.secure is None:
        raise UserError("--log-denials: only with --secure")
    secure, made = secure_directory(args.secure, n, router=not args.connect)
    env = dict(os.environ)
    env.update({ENV_CONNECT: endpoint, ENV_RUN: run_id, "PYTHONUNBUFFERED": "1"})
    env.pop(ENV_SECURE_DIR, None)
    if secure is not None:  # every node on mTLS; the router with the run's ACL
        env[ENV_SECURE_DIR] = secure
    if args.lowlatency:  # every node and the router: a run's transports must agree
        env[ENV_LOWLATENCY] = "1"
    if args.router_timeout is not None:
        env[ENV_ROUTER_TIMEOUT] = repr(args.router_timeout)
    # One BLAS thread per node: N agents on few cores gain nothing from more, and each
    # OpenBLAS thread costs memory.
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    scenario_args = scenario_argv(
        args.scenario, args.set, args.robots, args.duration, args.latency, args.seed
    )
    world_args = [
        "world", *scenario_args, f"--mode={args.mode}",
        *([] if args.speed is None else [f"--speed={args.speed!r}"]),
        f"--start-timeout={args.start_timeout!r}", f"--peer-timeout={args.peer_timeout!r}",
        "--progress-lines",
    ]  # fmt: skip
    if args.agent_rate:
        world_args.append(f"--agent-rate={args.agent_rate!r}")
    if args.coordinator_rate:
        world_args.append(f"--coordinator-rate={args.coordinator_rate!r}")
    # every node but the world and the router: the start timeout, and -v for -v (docs/cli.md)
    timeout = [f"--start-timeout={args.start_timeout!r}", *(["-v"] if args.verbose else [])]
    if args.verbose:
        world_args.append("-v")
    router_args = ["router", f"--listen={endpoint}", *(["-v"] if args.verbose else [])]
    agent_args = timeout
    if secure is not None:
        router_args += [f"--robots={n}"] + (["--log-denials"] if args.log_denials else [])
        agent_args = [*timeout, "--cert=agent-{i}"]  # each agent's id is its certificate's

    launch = Launch(total_ticks=scenario.n_ticks, dt=scenario.sim.dt)
    launch.quiet = args.quiet
    launch.progress_lines = not (args.no_progress or args.quiet)
    stop: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        stop.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    started = time.monotonic()
    try:
        if not args.connect:
            router = Node("router", node_argv(*router_args))
            launch.start(router, env)
            launch.router_env = env
            deadline = time.monotonic() + ROUTER_READY_S
            while not launch.router_ready and router.status is None and not stop:
                if time.monotonic() > deadline:
                    break
                launch.pump(0.05)
            if not launch.router_ready:
                launch.signal_all(signal.SIGTERM, launch.alive())
                raise UserError(f"the router did not come up on {endpoint}")
        launch.start(Node("world", node_argv(*world_args)), env)
        launch.start(Node("coordinator", node_argv("coordinator", *timeout)), env)
        live = [f"--live={args.live}"] if args.live else []
        recorder_args = ["--log-stdin", *live, *timeout]
        recorder = node_argv("record", f"--output={output}", *recorder_args)
        launch.start(Node("recorder", recorder), env, log_sink=True)
        recorder_restarts = 0 if args.restart == "never" else args.max_restarts
        parts = RecorderParts(output, recorder_args, env, recorder_restarts)
        launch.start_agents(n, agent_args, env)
        names = ", ".join(f"{node.name}={node.pid}" for node in launch.nodes)
        launch.info(
            f"swarm run: run {run_id} on {endpoint}{' (tls)' if secure else ''}: "
            f"{len(launch.nodes)} node processes "
            f"(N={n} agents + {len(launch.nodes) - n}): {names}"
        )
        if args.verbose:  # each node's command line; the progress as lines, not a bar
            for node in launch.nodes:
                launch.say(f"swarm run: {node.name}: {' '.join(node.argv)}")
        show_bar = not (args.no_progress or args.quiet or args.verbose) and sys.stderr.isatty()
        if show_bar:
            tqdm.monitor_interval = 0  # no monitor thread
            launch.bar = tqdm(total=scenario.n_ticks, unit="tick", unit_scale=True)
        restarts = None
        if args.restart == "on-failure" and args.max_restarts > 0:
            restarts = Restarts(args.max_restarts, env, agent_args, timeout)
        status = _supervise(launch, stop, args.peer_timeout, restarts, parts)
    finally:
        launch.end_logs(force=True)
        for node in launch.alive():
            launch.signal_all(signal.SIGKILL, [node])
        if launch.zygote is not None:
            stop_zygote(launch.zygote)
        if launch.bar is not None:
            launch.bar.close()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if made and secure is not None:
            shutil.rmtree(secure, ignore_errors=True)
    wall = time.monotonic() - started
    failed = [n for n in launch.nodes
              if n.status not in (0, None) and n.name != "router" and not n.replaced]  # fmt: skip
    for node in failed:
        for line in node.tail:  # what it said last, if --quiet kept it back
            launch.say(f"[{node.name}] {line}")
        launch.say(f"swarm run: {node.name} (pid {node.pid}) exited with status {node.status}")
    if output.exists():
        traces = [output, *(p for p in parts.written if p.exists())]
        launch.info(f"swarm run: trace {', '.join(map(str, traces))} ({wall:.1f} s wall)")
        if not stop and (args.plots or args.video or not (args.no_analysis or args.quiet)):
            _analysis(traces, args, launch)
    if stop:
        return EXIT_INTERRUPTED
    return status if status != EXIT_OK else (EXIT_FAILED if failed else EXIT_OK)


def _check_writable(output: Path) -> None:
    """Fail before any process starts if the trace cannot be written (one line, status 2):
    otherwise the recorder's failure left the world waiting out its start barrier."""
    existed = output.exists()
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
        with output.open("ab"):
            pass
    except OSError as exc:
        raise UserError(f"{output}: {exc.strerror or exc}") from None
    if not existed:
        output.unlink()


@dataclass
class Restarts:
    """``--restart on-failure``: an agent or the coordinator that dies during the run (a
    non-zero exit or a signal) is started again, as its own process, up to ``limit`` times
    each; the new one joins the run in progress (docs/reliability.md). An agent that exits
    0 (it was asked to stop) is not restarted: the world brakes its robot."""

    limit: int
    env: dict[str, str]
    agent_args: list[str]
    coordinator_args: list[str]
    done: dict[str, int] = field(default_factory=dict)
    dead_since: dict[int, float] = field(default_factory=dict)  # pid -> when its exit was seen

    def due(self, node: Node, now: float) -> bool:
        """RESTART_DELAY_S after its exit was seen: a node that left because the router died
        exits while the router's own exit is still under way, and must not be restarted
        against no router (it would fail to connect, status 2)."""
        seen = self.dead_since.setdefault(node.pid, now)
        return now - seen >= RESTART_DELAY_S

    def argv(self, name: str) -> list[str] | None:
        if name == "coordinator":
            return node_argv("coordinator", *self.coordinator_args)
        if name.startswith("agent#"):
            i = name.removeprefix("agent#")  # "{i}": the secure profile's --cert=agent-{i}
            return node_argv("agent", *(a.replace("{i}", i) for a in self.agent_args))
        return None

    def restart(self, launch: Launch, router_alive: Callable[[], bool]) -> None:
        now = time.monotonic()
        for node in list(launch.nodes):
            if node.replaced or node.status in (None, EXIT_OK, EXIT_USAGE):
                continue
            if node.proc is None and launch.zygote_eof:
                # The zygote died and took its agents along (SIGTERM): the launcher's own
                # machinery failed, not a robot's process. Not restarted; the world ends
                # the run once every agent is gone (docs/reliability.md).
                continue
            argv = self.argv(node.name)
            if argv is None or self.done.get(node.name, 0) >= self.limit:
                continue
            if not self.due(node, now) or not router_alive():
                continue
            node.replaced = True
            self.done[node.name] = self.done.get(node.name, 0) + 1
            again = Node(node.name, argv, restart=True)
            launch.start(again, self.env)
            launch.say(f"swarm run: {node.name} (pid {node.pid}) exited with status "
                       f"{node.status}; restarted as pid {again.pid} "
                       f"({self.done[node.name]} of {self.limit})")  # fmt: skip


@dataclass
class RecorderParts:
    """A recorder that dies during the run is started again, up to ``restarts`` times; the
    run goes on meanwhile (the world does not wait for an observer). Restart k writes
    ``<trace>.part<k+1>.mcap``, which ``swarm analyze TRACE PART2 ...`` joins."""

    output: Path
    argv: list[str]  # swarm record's flags but --output and --part
    env: dict[str, str]
    restarts: int
    written: list[Path] = field(default_factory=list)  # the later parts, in order
    handled: set[int] = field(default_factory=set)  # pids of the recorders seen dead

    def next_path(self) -> Path:
        return self.output.with_name(f"{self.output.stem}.part{len(self.written) + 2}.mcap")


def _restart_recorder(launch: Launch, parts: RecorderParts) -> None:
    """Start a recorder again if the one of the run ended while the world is still running
    and the run is not being stopped, whatever its status (a SIGTERM'd one exits 0: the rest
    of the run would still go unrecorded) but 2, bad input, which stops the run."""
    dead = [n for n in launch.nodes if n.name == "recorder" and n.pid not in parts.handled
            and n.status not in (None, EXIT_USAGE)]  # fmt: skip
    if not dead or not launch.alive({"world"}):
        return
    old = dead[0]
    parts.handled.add(old.pid)
    if len(parts.written) >= parts.restarts:
        launch.say(f"swarm run: the recorder exited with status {old.status}; not restarted "
                   f"({parts.restarts} restarts at most): the trace ends there")  # fmt: skip
        return
    old.replaced = True  # its exit is not the run's failure: the new part takes over
    path = parts.next_path()
    part = len(parts.written) + 2
    parts.written.append(path)
    argv = node_argv("record", f"--output={path}", f"--part={part}", *parts.argv)
    launch.start(Node("recorder", argv, restart=True), parts.env, log_sink=True)
    launch.say(f"swarm run: the recorder exited with status {old.status} (last progress: "
               f"tick {launch.last_tick}); restarted it (pid {launch.nodes[-1].pid}), part "
               f"{part}: {path}")  # fmt: skip


def _supervise(
    launch: Launch,
    stop: list[int],
    peer_timeout: float,
    restarts: Restarts | None = None,
    parts: RecorderParts | None = None,
) -> int:
    """Wait for the run to end; on a signal, end it in order. Returns the launcher status."""
    members = {n.name for n in launch.nodes if n.name != "router"}
    own_router = bool(launch.alive({"router"}))
    stopping_since: float | None = None
    terminated_since: float | None = None
    failed_early: Node | None = None
    while launch.alive(members):
        launch.pump(0.2)
        now = time.monotonic()
        world_done = not launch.alive({"world"})
        if not stop and not world_done:
            _restart_router(launch)
        # A node that exits on bad input (a full disk, a bad flag: status 2), or any node
        # that fails before the first tick, cannot take part: the world would find out only
        # at its start barrier. Later losses the world sees itself (the member's token).
        early = launch.started == 0.0
        failed = [n for n in launch.nodes if n.name != "router" and n.status not in (None, 0)
                  and (n.status == EXIT_USAGE or early)]  # fmt: skip
        running = not (early or world_done or stop or stopping_since is not None)
        if restarts is not None and running:
            restarts.restart(launch, lambda: not own_router or bool(launch.alive({"router"})))
        if failed and failed_early is None and not world_done and stopping_since is None:
            failed_early = failed[0]
            launch.say(f"swarm run: {failed_early.name} exited with status "
                       f"{failed_early.status}; stopping the run")  # fmt: skip
            stopping_since = now
            launch.signal_all(signal.SIGINT, launch.alive({"world"}))
        if parts is not None and stopping_since is None and not stop and launch.started:
            _restart_recorder(launch, parts)
        if stop and stopping_since is None:
            stopping_since = now
            launch.info("swarm run: stopping the run")  # -q: the status (130) says it
            launch.signal_all(signal.SIGINT, launch.alive({"world"}))
        if len(stop) > 1:  # a second Ctrl-C: everything ends now
            launch.say("swarm run: second signal: killing every node")
            launch.signal_all(signal.SIGKILL, launch.alive(members))
            if launch.zygote is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(launch.zygote.proc.pid, signal.SIGKILL)
            launch.wait(lambda: launch.alive(members), KILL_GRACE_S)
            break
        overdue = stopping_since is not None and now - stopping_since > STOP_GRACE_S
        if overdue and terminated_since is None:
            terminated_since = now
            launch.signal_all(signal.SIGTERM, launch.alive(members))
        if world_done and terminated_since is None:
            # the world has ended the run; the others follow within the peer timeout
            grace = peer_timeout + 5.0
            if launch.wait(lambda: launch.alive(members), grace):
                break
            launch.say(f"swarm run: nodes still running {grace:g} s after the world ended")
            terminated_since = time.monotonic()
            launch.signal_all(signal.SIGTERM, launch.alive(members))
        if terminated_since is not None and now - terminated_since > KILL_GRACE_S:
            launch.signal_all(signal.SIGKILL, launch.alive(members))
    router = launch.alive({"router"})
    launch.signal_all(signal.SIGTERM, router)
    if not launch.wait(lambda: launch.alive({"router"}), KILL_GRACE_S):
        launch.signal_all(signal.SIGKILL, launch.alive({"router"}))
        launch.wait(lambda: launch.alive({"router"}), KILL_GRACE_S)
    launch.pump(0)
    world = next((n for n in launch.nodes if n.name == "world"), None)
    if any(n.status == EXIT_USAGE and not n.restart for n in launch.nodes):
        return EXIT_USAGE  # bad input (a full disk, an unwritable trace): as the node said
    return EXIT_OK if world is not None and world.status == 0 else EXIT_FAILED


def _restart_router(launch: Launch) -> None:
    """A router that died during the run is started again on the same endpoint, up to
    ROUTER_RESTARTS times: the nodes wait for it (--router-timeout), reconnect and resume
    where they stopped (docs/reliability.md, "Router lost")."""
    if launch.router_env is None or launch.alive({"router"}):
        return
    dead = [n for n in launch.nodes if n.name == "router"][-1]
    if launch.router_restarts >= ROUTER_RESTARTS:
        return
    launch.router_restarts += 1
    launch.say(f"swarm run: the router (pid {dead.pid}) exited with status {dead.status}; "
               f"restarting it ({launch.router_restarts} of {ROUTER_RESTARTS})")  # fmt: skip
    launch.start(Node("router", dead.argv), launch.router_env)


def _analysis(traces: list[Path], args: argparse.Namespace, launch: Launch) -> None:
    """The summary (unless --no-analysis or --quiet) and, with --plots, the figures: one
    reading of the trace (and its later parts) for both."""
    try:
        run = read_run(*traces, commands=False)
        result = analyze(run)
        if not (args.no_analysis or args.quiet):
            realtime = realtime_stats(traces, run.metadata)
            extra = extra_lines(run, realtime, age_of_information(run))
            print("\n".join([*summary_lines(result, run), *extra]), flush=True)
        if args.plots:
            style = PlotStyle(args.format, not args.no_title)
            for path in write_plots(run, result, Path(args.plots), style):
                launch.info(f"swarm run: plot {path}")
        if args.video:
            launch.info(f"swarm run: {video_line(film(run, args))}")
    except Exception as exc:  # the run itself succeeded; a failing summary is only reported
        print(f"swarm run: analysis failed: {exc}", file=sys.stderr)


if __name__ == "__main__":  # python -m swarm.cli.launcher zygote FD,FD,... [AGENT ARGS]
    if len(sys.argv) < 3 or sys.argv[1] != "zygote":
        sys.exit(EXIT_USAGE)
    sys.exit(zygote_main([int(fd) for fd in sys.argv[2].split(",")], sys.argv[3:]))
