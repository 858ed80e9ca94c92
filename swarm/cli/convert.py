"""``swarm convert``: a trace's copy with every wire channel as JSON (swarm.trace.convert)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from swarm.config.errors import UserError
from swarm.trace.convert import convert


def default_output(trace: Path) -> Path:
    """``runs/x.mcap`` -> ``runs/x.json.mcap``."""
    return trace.with_name(f"{trace.stem}.json.mcap")


def run_convert(args: argparse.Namespace) -> int:
    source = Path(args.trace)
    if not source.is_file():
        raise UserError(f"{source}: {'not a file' if source.exists() else 'no such file'}")
    target = Path(args.output) if args.output else default_output(source)
    done = convert(source, target)
    if args.quiet:
        return 0
    print(
        f"{target}: {done.messages} messages on {done.channels} channels "
        f"({done.reencoded} wire messages re-encoded as JSON)"
    )
    notes = []
    if done.truncated:
        notes.append(f"{source}: truncated (no footer): converted up to its last whole record")
    for what, counts in (("failed validation", done.invalid), ("of no known kind", done.unknown)):
        for topic, n in sorted(counts.items()):
            notes.append(f"{topic}: {n} messages {what}, left out")
    for note in notes:
        print(f"swarm convert: {note}", file=sys.stderr)
    if args.verbose:  # each channel: what a Foxglove message path starts with
        for topic in sorted(done.schema_of):
            print(f"  {topic:<24} {done.schema_of[topic]:<24} {done.per_topic[topic]:>9} messages")
    return 0
