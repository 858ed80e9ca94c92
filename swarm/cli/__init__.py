"""The ``swarm`` command line: ``main(argv)`` and each subcommand's handler."""

import os
import signal
import sys
import threading
from types import FrameType

from swarm.config.errors import EXIT_INTERRUPTED  # no import of its own: loads at once


def _interrupted_while_loading(_signum: int, _frame: FrameType | None) -> None:
    # Nothing is open yet: the status and the one line main() gives a Ctrl-C, no traceback.
    print("swarm: interrupted", file=sys.stderr, flush=True)
    os._exit(EXIT_INTERRUPTED)


# Loading the CLI's modules (numpy, pydantic, ...) takes a second or more on a busy machine; a
# Ctrl-C then (a node stopped as it starts) would end in a KeyboardInterrupt traceback from
# the import machinery. Only while they load: afterwards main() handles it.
_previous = None
if threading.current_thread() is threading.main_thread():
    _previous = signal.signal(signal.SIGINT, _interrupted_while_loading)
try:
    from swarm.cli.main import main
finally:
    if _previous is not None:
        signal.signal(signal.SIGINT, _previous)

__all__ = ["main"]
