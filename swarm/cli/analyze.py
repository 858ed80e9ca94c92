"""``swarm analyze``: the metrics of a trace, as a summary, as JSON, or as plots."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from swarm.analysis.metrics import analyze
from swarm.analysis.netstats import latency_stats
from swarm.analysis.plots import PlotStyle, write_plots
from swarm.analysis.summary import gaps_line, summary_lines
from swarm.config.errors import UserError
from swarm.trace.reader import read_run


def run_analyze(args: argparse.Namespace) -> int:
    path = Path(args.trace)
    if not path.is_file():
        raise UserError(f"{path}: {'not a file' if path.exists() else 'no such file'}")
    run = read_run(path, commands=False)
    result = analyze(run)
    if run.truncated:  # the JSON says it too ("truncated"); stderr keeps stdout the document
        print(f"swarm analyze: {path}: truncated (no footer; its writer was killed or the disk "
              f"filled): {run.n_ticks} complete ticks read", file=sys.stderr)  # fmt: skip
    if args.json:
        print(json.dumps({**result.to_json(), "latency": latency_stats(path)}, indent=2))
    elif not args.quiet:
        print("\n".join(summary_lines(result)))
        gaps = gaps_line(run)
        if gaps is not None:
            print(gaps)
    if args.plots:
        try:
            style = PlotStyle(args.format, not args.no_title)
            written = write_plots(run, result, Path(args.plots), style)
        except OSError as exc:
            raise UserError(f"{args.plots}: {exc.strerror or exc}") from None
        # With --json, stdout is exactly the JSON document, so the file list goes to stderr.
        for file in [] if args.quiet else written:
            print(f"plot: {file}", file=sys.stderr if args.json else sys.stdout)
    return 0
