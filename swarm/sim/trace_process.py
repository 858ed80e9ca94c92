"""The reference's trace written by a second process, so that the loop and the writer each
have a core (docs/performance.md, "Trace writing").

The loop stacks each block of ticks into a :class:`~swarm.sim.tracing.TickBlock` (a few
arrays) and pickles it down a pipe to ``python -m swarm.sim.trace_process``, which builds,
encodes, summarises, compresses and writes it with :class:`~swarm.sim.tracing.BlockWriter`:
the same file the loop would write itself. A thread would not do: building the messages is
pure Python, which holds the GIL. The child is a fresh interpreter (``subprocess``, not a
fork: a forked Zenoh runtime would deadlock, and this one needs none), reads its job and then
blocks from its stdin until EOF, and then closes the trace; so the trace is whole however the
parent ends, even killed (-9), up to the last block it sent. The parent's blocks go through
a bounded queue and a sender thread (the loop pickles each block; the thread writes it with
one ``os.write``, which releases the GIL while the pipe is full), so the loop runs on while
the child starts its interpreter (~0.3 s, 3,000 ticks at N = 4); a full queue is the
back-pressure on a loop that outruns the writer.

The child ignores SIGINT and SIGTERM, which a terminal sends to the whole process group: the
parent decides when the run stops (between ticks) and the child writes what it was sent. It
reports an ``OSError`` (the output cannot be written, a full disk) as one line on stderr,
``<errno> <text>``, and exits 1; the parent raises it as an ``OSError`` again.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import queue
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from typing import BinaryIO, cast

from swarm.channel.model import rk_omitted
from swarm.config.scenario import LoadedScenario
from swarm.sim.tracing import BlockWriter, TickBlock, scene_every
from swarm.trace.writer import TraceWriter
from swarm.wire.keys import Keys


@dataclass(frozen=True)
class TraceJob:
    """What the writer process needs to open the trace."""

    path: str
    run_id: str
    loaded: LoadedScenario
    producer: str
    extra_metadata: dict[str, str]


QUEUED_BLOCKS = 32  # blocks the loop may run ahead of the pipe (~4 MB at N = 4)


class TraceProcess:
    """The parent's end: :meth:`write` sends a block, :meth:`close` waits for the trace."""

    def __init__(self, job: TraceJob) -> None:
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "swarm.sim.trace_process"],
            stdin=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        self._pipe = cast(BinaryIO, self._proc.stdin)
        self._closed = False
        self._error: OSError | None = None
        self._broken = threading.Event()
        self._queue: queue.Queue[bytes | None] = queue.Queue(QUEUED_BLOCKS)
        self._sender = threading.Thread(target=self._send, name="trace-sender", daemon=True)
        self._queue.put(_pickled(job))
        self._sender.start()

    def _send(self) -> None:
        # One os.write per block, which holds no GIL while it blocks on a full pipe:
        # pickle.dump into the pipe wrote each array separately, and the thread then waited
        # for the GIL after every one (up to the loop's 5 ms switch interval), so the writer
        # starved: 5,500 ticks/s at N = 4 on an idle machine, the queue full.
        fd = self._pipe.fileno()
        while (data := self._queue.get()) is not None:
            if self._broken.is_set():
                continue  # drained, so that a put never waits on a queue nobody empties
            try:
                view = memoryview(data)
                while view:
                    view = view[os.write(fd, view) :]
            except OSError:  # BrokenPipeError: the writer has ended; close() says why
                self._broken.set()

    def write(self, block: TickBlock) -> None:
        if self._broken.is_set():
            self.close()  # raises the writer's error, if it gave one
            raise self._error or OSError("the trace writer process ended early")
        self._queue.put(_pickled(block))

    def close(self) -> None:
        """Wait for the writer to close the trace; raises its OSError if it had one."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._sender.join()
        with contextlib.suppress(BrokenPipeError):
            self._pipe.close()
        assert self._proc.stderr is not None
        error = self._proc.stderr.read().decode("utf-8", "replace").strip()
        if self._proc.wait() != 0:
            code, _, text = error.rpartition("\n")[2].partition(" ")
            if code.isdigit():
                self._error = OSError(int(code), text)
            else:
                self._error = OSError(f"the trace writer failed: {error or self._proc.returncode}")
            raise self._error  # and again on any later write (the loop's last block)

    def __enter__(self) -> TraceProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _pickled(item: object) -> bytes:
    return pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL)


def _serve(stream: BinaryIO) -> None:
    job = cast(TraceJob, pickle.load(stream))
    scenario = job.loaded.scenario
    every, omit_rk = scene_every(scenario), rk_omitted("lockstep", scenario)
    keys = Keys(job.run_id)
    with TraceWriter(job.path, keys, job.loaded, job.producer, job.extra_metadata) as writer:
        blocks = BlockWriter(writer, scenario, every, omit_rk)
        while True:
            try:
                block = cast(TickBlock, pickle.load(stream))
            except EOFError:
                return
            blocks.write(block)


def main() -> int:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    try:
        _serve(sys.stdin.buffer)
    except OSError as exc:
        print(f"{exc.errno or 0} {exc.strerror or exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
