"""``python -m swarm.cli``: what the launcher starts for every node."""

import sys

from swarm.cli.main import entry

sys.exit(entry())
