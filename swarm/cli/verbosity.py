"""What ``-q`` leaves out and ``-v`` adds (docs/cli.md, "Output"; the help of each command is
its row of :data:`swarm.cli.args.VERBOSITY`): the shared pieces.

- :func:`errors_only`: a node command's ``-q``: of what it writes on stderr, only its errors
  (and a traceback, should one ever come) get through; its log lines are classified as the
  trace's ``/log`` channel classifies them (:func:`swarm.trace.plottable.log_level`).
- a node command's ``-v``: :mod:`swarm.cli.node_output`.
- :func:`channel_lines`: the messages per channel of a trace (``analyze -v``, ``simulate -v``).
"""

from __future__ import annotations

import io
import sys
from collections.abc import Iterator
from contextlib import contextmanager, redirect_stderr
from typing import TextIO

from swarm.trace.plottable import LOG_ERROR, log_level


class _ErrorsOnly(io.StringIO):
    """A text stream that passes on whole lines that are errors, and tracebacks (a StringIO
    only for its type: nothing is kept in it)."""

    def __init__(self, target: TextIO) -> None:
        super().__init__()
        self.target = target
        self._partial = ""
        self._traceback = False

    def write(self, text: str, /) -> int:
        lines = (self._partial + text).split("\n")
        self._partial = lines.pop()
        for line in lines:
            self._traceback = self._traceback or line.startswith("Traceback (most recent")
            if self._traceback or log_level(line) == LOG_ERROR:
                self.target.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        self.target.flush()

    def isatty(self) -> bool:
        return False  # no progress bar under -q


@contextmanager
def errors_only(quiet: bool) -> Iterator[None]:
    """With ``quiet``, only error lines reach stderr inside the block."""
    if not quiet:
        yield
        return
    stream = _ErrorsOnly(sys.stderr)
    with redirect_stderr(stream):
        try:
            yield
        finally:
            stream.write("\n" if stream._partial else "")
            stream.flush()


def channel_lines(counts: dict[str, int]) -> list[str]:
    """Each topic of a trace with its messages (``RunData.channel_counts``: every channel,
    read or not)."""
    width = max((len(topic) for topic in counts), default=0)
    lines = [f"  messages              {sum(counts.values())} on {len(counts)} channels"]
    lines += [f"    {topic:<{width}} {n:>9}" for topic, n in sorted(counts.items())]
    return lines
