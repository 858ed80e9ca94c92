"""``swarm analyze``: the metrics of a trace, as a summary, as JSON, or as plots."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from swarm.analysis.information import age_of_information
from swarm.analysis.judge import judge
from swarm.analysis.metrics import analyze
from swarm.analysis.netstats import latency_stats, realtime_stats
from swarm.analysis.plots import PlotStyle, write_plots
from swarm.analysis.summary import extra_lines, judge_window, summary_lines
from swarm.cli.args import check_video_path
from swarm.cli.verbosity import channel_lines
from swarm.cli.video import film, video_line
from swarm.config.errors import UserError
from swarm.trace.reader import RunData, read_run


def run_analyze(args: argparse.Namespace) -> int:
    check_video_path(args)
    paths = [Path(args.trace), *(Path(p) for p in getattr(args, "more", []))]
    for path in paths:
        if not path.is_file():
            raise UserError(f"{path}: {'not a file' if path.exists() else 'no such file'}")
    run = read_run(*paths, commands=False)
    result = analyze(run)
    information = age_of_information(run)
    for line in [] if args.quiet else _part_lines(run):  # stderr keeps stdout the document
        print(f"swarm analyze: {line}", file=sys.stderr)
    realtime = realtime_stats(paths, run.metadata)
    if args.json:
        judged = judge(run, result, judge_window(result)).to_json()
        aoi = None if information is None else information.to_json()
        late = {} if realtime is None else {"realtime": realtime}  # realtime traces only
        document = {
            **result.to_json(),
            **_parts_json(run, paths),
            **late,
            "judgement": judged,
            "age_of_information": aoi,
        }
        print(json.dumps(document, indent=2))
    elif not args.quiet:
        print("\n".join(summary_lines(result, run)))
        for extra in extra_lines(run, realtime, information):
            print(extra)
        if len(run.parts) > 1:
            print(_joined_line(run))
    if args.verbose:  # with --json on stderr: stdout stays the document
        print(
            "\n".join(channel_lines(run.channel_counts)),
            file=sys.stderr if args.json else sys.stdout,
        )
    if args.plots:
        try:
            style = PlotStyle(args.format, not args.no_title)
            written = write_plots(run, result, Path(args.plots), style)
        except OSError as exc:
            raise UserError(f"{args.plots}: {exc.strerror or exc}") from None
        # With --json, stdout is exactly the JSON document, so the file list goes to stderr.
        for file in [] if args.quiet else written:
            print(f"plot: {file}", file=sys.stderr if args.json else sys.stdout)
    if args.video:
        video = film(run, args)
        if not args.quiet:
            print(video_line(video), file=sys.stderr if args.json else sys.stdout)
    return 0


def _part_lines(run: RunData) -> list[str]:
    """What a reader must know about each file: cut short, or a later part of a run."""
    out = []
    for part in run.parts:
        if part.truncated:
            out.append(f"{part.path}: truncated (no footer; its writer was killed or the disk "
                       f"filled): {part.ticks} complete ticks read")  # fmt: skip
        if part.joined_at is not None and len(run.parts) == 1:
            out.append(f"{part.path}: part {part.part} of run {run.metadata.get('run_id')}, "
                       f"recorded from tick {part.joined_at}: the earlier ticks are in "
                       "another file (swarm analyze TRACE PART2 ... joins them)")  # fmt: skip
    return out


def _joined_line(run: RunData) -> str:
    parts = ", ".join(f"{p.first_tick}-{p.last_tick}" for p in run.parts)
    gaps = ", ".join(f"{a}-{b}" for a, b in run.gaps) or "none"
    return (f"  parts                 {len(run.parts)} (ticks {parts}); not recorded: "
            f"{run.gap_ticks} ticks ({gaps})")  # fmt: skip


def _parts_json(run: RunData, paths: list[Path]) -> dict[str, Any]:
    """``latency`` (one file; with several, each part has its own), and for the parts of a
    run (several files, or one later part alone) ``parts`` and ``gaps``; a whole run's
    single file keeps the document it always had."""
    if len(paths) == 1:
        (part,) = run.parts
        if part.joined_at is None:
            return {"latency": latency_stats(paths[0])}
        return {"latency": latency_stats(paths[0]), "parts": [part.to_json()], "gaps": []}
    return {
        "latency": None,
        "parts": [{**p.to_json(), "latency": latency_stats(p.path)} for p in run.parts],
        "gaps": [{"first_tick": a, "last_tick": b, "ticks": b - a + 1} for a, b in run.gaps],
    }
