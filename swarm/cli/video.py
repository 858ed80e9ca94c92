"""``--video``: film a run that has been read (``swarm analyze``, ``simulate``, ``run``), with
a progress bar on a terminal and one line saying what was written."""

from __future__ import annotations

import argparse
import sys

from tqdm import tqdm

from swarm.analysis.video import VideoOptions, VideoWritten, write_video
from swarm.config.errors import UserError
from swarm.trace.reader import RunData


def film(run: RunData, args: argparse.Namespace) -> VideoWritten:
    """Write ``args.video`` from ``run``, with a progress bar on a terminal unless ``-q``
    (or ``--no-progress``)."""
    options = VideoOptions(args.fps, args.video_speed, tuple(args.video_size), args.video_view)
    show = not (args.quiet or getattr(args, "no_progress", False)) and sys.stderr.isatty()
    with tqdm(total=None, unit="frame", desc="video", disable=not show, leave=False) as bar:

        def on_frame(done: int, total: int) -> None:
            bar.total = total
            bar.update(1)

        try:
            written = write_video(run, args.video, options, on_frame)
        except OSError as exc:
            raise UserError(f"{args.video}: {exc.strerror or exc}") from None
        except (ValueError, RuntimeError) as exc:  # no tick to film; ffmpeg refused the file
            raise UserError(f"{args.video}: {exc}") from None
    return written


def video_line(written: VideoWritten) -> str:
    """What was written, for the command's output."""
    return (
        f"video: {written.path} ({written.frames} frames, {written.seconds:.1f} s at"
        f" {written.fps:g} fps, {written.speed:g}x sim speed)"
    )
