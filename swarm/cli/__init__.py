"""The ``swarm`` command line: ``main(argv)`` and each subcommand's handler."""

from swarm.cli.main import main

__all__ = ["main"]
