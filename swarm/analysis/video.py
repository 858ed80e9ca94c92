"""A run as a video (``--video FILE.mp4|FILE.gif``): the robots, their alpha-links and
trails, the obstacles with their r^beta sensing circles, the target with its r^tau circle,
the sim time and r_k^alpha, frame by frame.

Which tick each frame shows and where the camera looks are pure functions of the run
(:func:`frame_ticks`, :func:`follow_window`); :class:`FrameRenderer` draws a frame with one
matplotlib figure whose artists are updated in place (no pyplot, the Agg canvas); the frames
go to the ffmpeg that the ``imageio-ffmpeg`` wheel ships, so no system ffmpeg is needed.
An ``.mp4`` is H.264 (yuv420p, what players and slides accept); a ``.gif`` is encoded with a
palette made from the whole video (ffmpeg's palettegen/paletteuse), so its colours stay true.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass
from pathlib import Path

import imageio_ffmpeg
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from swarm.analysis.plots import robot_colors
from swarm.trace.reader import RunData
from swarm.trace.scene import neighbour_pairs

FORMATS = (".mp4", ".gif")
DEFAULT_FPS = 25.0
DEFAULT_SIZE = (960, 540)  # px: 16:9, sharp on a slide, small enough to mail
DEFAULT_LENGTH_S = 20.0  # without --video-speed, the whole run lasts this long
TRAIL_S = 30.0  # sim seconds of each robot's path drawn behind it
TRAIL_POINTS = 60  # per robot and frame: enough for a smooth curve
FOLLOW_QUANTILE = 0.95  # the follow window holds the swarm this often (a split may leave it)
DPI = 100
VIEWS = ("follow", "whole")
MAIN_BOX = (0.07, 0.08, 0.91, 0.85)  # the field's axes in figure fractions
INSET_BOX = (0.74, 0.02, 0.25, 0.3)  # the follow view's overview, in the field's fractions


@dataclass(frozen=True)
class VideoOptions:
    """How a run is filmed: the frame rate, sim seconds per video second (None: the whole
    run in :data:`DEFAULT_LENGTH_S`), frame size in pixels, and the camera (``follow``: a
    window on the swarm's centroid with an overview inset; ``whole``: the whole field)."""

    fps: float = DEFAULT_FPS
    speed: float | None = None
    size: tuple[int, int] = DEFAULT_SIZE
    view: str = "follow"

    def speed_for(self, duration_s: float) -> float:
        if self.speed is not None:
            return self.speed
        # two significant digits: 599.99 s of paper-fig5 is 30x, not 29.9995x
        return float(f"{max(duration_s, 1e-9) / DEFAULT_LENGTH_S:.2g}")


def frame_ticks(t: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """Index into ``t`` (sorted sim times) of the tick each frame shows: frame f is sim time
    ``t[0] + f * speed / fps``, drawn from the last tick at or before it; the last frame is
    the last tick at or before the end (a video never shows a time the run did not reach)."""
    if len(t) == 0:
        return np.zeros(0, dtype=np.int64)
    step = speed / fps
    frames = int(np.floor((t[-1] - t[0]) / step + 1e-9)) + 1
    times = t[0] + step * np.arange(frames)
    shown: np.ndarray = np.searchsorted(t, times + 1e-9, side="right") - 1
    out: np.ndarray = np.maximum(shown, 0).astype(np.int64)
    return out


def follow_window(p: np.ndarray, minimum_half: float) -> float:
    """Half the side of the follow view's square (m): the swarm's spread around its centroid
    (its :data:`FOLLOW_QUANTILE` over the run) with a margin, at least ``minimum_half``. One
    size for the whole video, so the picture never zooms while the viewer watches."""
    centroid = p.mean(axis=1, keepdims=True)
    reach = np.linalg.norm(p - centroid, axis=-1).max(axis=1)
    return float(max(1.6 * np.quantile(reach, FOLLOW_QUANTILE) + 5.0, minimum_half))


def whole_extent(run: RunData) -> tuple[float, float, float, float]:
    """x0, x1, y0, y1 of every robot, obstacle circle and target circle of the run."""
    ctrl = run.controller
    points = [run.p.reshape(-1, 2)]
    obstacles = run.obstacle_p.reshape(-1, 2)
    obstacles = obstacles[~np.isnan(obstacles).any(axis=1)]
    points += [obstacles - ctrl["r_beta"], obstacles + ctrl["r_beta"]]
    points += [run.target_p - ctrl["r_tau"], run.target_p + ctrl["r_tau"]]
    low, high = np.concatenate(points).min(axis=0), np.concatenate(points).max(axis=0)
    pad = 0.03 * float(max(high - low))
    return float(low[0] - pad), float(high[0] + pad), float(low[1] - pad), float(high[1] + pad)


def fit_limits(
    extent: tuple[float, float, float, float], ratio: float
) -> tuple[float, float, float, float]:
    """``extent`` (x0, x1, y0, y1) widened along one axis, about its centre, so that its
    height over width is ``ratio`` (the axes' in pixels): one metre is as long in x as in y."""
    x0, x1, y0, y1 = extent
    width, height = x1 - x0, y1 - y0
    if height < ratio * width:
        pad = (ratio * width - height) / 2
        return x0, x1, y0 - pad, y1 + pad
    pad = (height / ratio - width) / 2
    return x0 - pad, x1 + pad, y0, y1


def _set_limits(ax: Axes, limits: tuple[float, float, float, float]) -> None:
    ax.set_xlim(limits[0], limits[1])
    ax.set_ylim(limits[2], limits[3])


def held_positions(p: np.ndarray) -> np.ndarray:
    """(T, M, 2) positions with a tick that lacks one (NaN: its message was not recorded)
    showing the last known one, or the first known before any: never a jump to (0, 0)."""
    out = p.copy()
    for i in range(1, len(out)):
        missing = np.isnan(out[i])
        out[i][missing] = out[i - 1][missing]
    for i in range(len(out) - 2, -1, -1):
        missing = np.isnan(out[i])
        out[i][missing] = out[i + 1][missing]
    known: np.ndarray = np.nan_to_num(out)  # an obstacle never recorded at all: the origin
    return known


def trail_segments(p: np.ndarray, last: int, first: int) -> list[np.ndarray]:
    """Each robot's path from tick index ``first`` to ``last`` (inclusive), at most
    :data:`TRAIL_POINTS` points: one (P, 2) polyline per robot."""
    stride = max(1, -(-(last - first) // TRAIL_POINTS))  # ceil: at most TRAIL_POINTS + 1
    rows = np.r_[np.arange(first, last, stride), last]
    return list(np.transpose(p[rows], (1, 0, 2)))


def _circles(ax: Axes, centres: np.ndarray, radius: float, color: str) -> list[Circle]:
    """A faint disc and a dashed rim per centre; moved each frame with ``set_center``."""
    out = []
    for centre in centres:
        disc = Circle(tuple(centre), radius, color=color, alpha=0.07, lw=0, zorder=1)
        rim = Circle(tuple(centre), radius, fill=False, color=color, ls="--", lw=0.9, zorder=1)
        ax.add_patch(disc)
        ax.add_patch(rim)
        out += [disc, rim]
    return out


class FrameRenderer:
    """One figure, drawn again for each frame; :meth:`frame` returns its RGB pixels."""

    def __init__(self, run: RunData, options: VideoOptions, speed: float) -> None:
        self.run, self.options = run, options
        width, height = options.size
        self.figure = Figure(figsize=(width / DPI, height / DPI), dpi=DPI)
        self.canvas = FigureCanvasAgg(self.figure)
        self.ax = self.figure.add_axes(MAIN_BOX)
        self.ax.grid(True, lw=0.4, alpha=0.5)
        self.ax.set_xlabel("x (m)", fontsize=8)
        self.ax.set_ylabel("y (m)", fontsize=8)
        self.ax.tick_params(labelsize=7)
        name = run.metadata.get("scenario", "run")
        self.figure.suptitle(
            f"{name}: {run.n_robots} robots, {speed:g}x sim speed", fontsize=10, y=0.985
        )
        self.extent = whole_extent(run)
        ctrl = run.controller
        self.half = follow_window(run.p, max(2.0 * ctrl["r0_alpha"], 1.5 * ctrl["r_beta"]))
        self._artists(self.ax)
        self.overview = self._overview() if options.view == "follow" else None
        if options.view == "whole":
            _set_limits(self.ax, fit_limits(self.extent, self._ratio(MAIN_BOX)))

    def _ratio(self, *boxes: tuple[float, float, float, float]) -> float:
        """Height over width, in pixels, of an axes box (nested boxes: an inset's)."""
        width, height = float(self.options.size[0]), float(self.options.size[1])
        for box in boxes:
            width, height = width * box[2], height * box[3]
        return height / width

    def _artists(self, ax: Axes) -> None:
        run, ctrl = self.run, self.run.controller
        colors = robot_colors(run.n_robots)
        self.obstacle_p = held_positions(run.obstacle_p)
        first_o = self.obstacle_p[0]
        self.obstacle_rings = _circles(ax, first_o, ctrl["r_beta"], "firebrick")
        (self.obstacles,) = ax.plot(*first_o.T, "X", color="firebrick", ms=8, zorder=3)
        self.target_ring = _circles(ax, run.target_p[:1], ctrl["r_tau"], "forestgreen")
        (self.target,) = ax.plot(*run.target_p[0], "*", color="forestgreen", ms=13, zorder=3)
        self.trails = LineCollection([], colors=colors, lw=1.0, alpha=0.55, zorder=2)
        self.links = LineCollection([], colors="0.35", lw=1.1, zorder=2)
        ax.add_collection(self.trails)
        ax.add_collection(self.links)
        self.robots = ax.scatter(
            run.p[0, :, 0],
            run.p[0, :, 1],
            s=36,
            c=colors,
            edgecolors="black",
            linewidths=0.5,
            zorder=4,
        )
        self.label = ax.text(
            0.01,
            0.985,
            "",
            transform=ax.transAxes,
            va="top",
            ha="left",
            fontsize=9,
            zorder=5,
            bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.85, "lw": 0.5},
        )
        ax.plot([], [], "o", color=colors[0], mec="black", mew=0.5, label="robot, its trail")
        ax.plot([], [], "-", color="0.35", label="$\\alpha$-link ($d \\leq r^\\alpha$)")
        ax.plot([], [], "X--", color="firebrick", label="obstacle, $r^\\beta$")
        ax.plot([], [], "*--", color="forestgreen", label="target, $r^\\tau$")
        ax.legend(loc="upper right", fontsize=7, framealpha=0.85)

    def _overview(self) -> tuple[Axes, Rectangle, Callable[[int], None]]:
        """The whole field in a corner: obstacles, target path, the swarm's path so far, and
        the follow window as a rectangle."""
        run = self.run
        inset = self.ax.inset_axes(INSET_BOX)
        inset.set_xticks([])
        inset.set_yticks([])
        _set_limits(inset, fit_limits(self.extent, self._ratio(MAIN_BOX, INSET_BOX)))
        inset.patch.set_alpha(0.85)
        obstacles = run.obstacle_p[-1]
        inset.plot(*obstacles.T, "X", color="firebrick", ms=3)
        inset.plot(*run.target_p.T, "-", color="forestgreen", lw=0.6)
        centroid = run.p.mean(axis=1)
        (path,) = inset.plot([], [], "-", color="tab:blue", lw=0.9)
        box = Rectangle((0, 0), 2 * self.half, 2 * self.half, fill=False, color="black", lw=0.8)
        inset.add_patch(box)

        def update(k: int) -> None:
            stride = max(1, k // 400)
            path.set_data(*centroid[: k + 1 : stride].T)

        return inset, box, update

    def frame(self, k: int) -> bytes:
        """The RGB24 pixels of the frame that shows tick index ``k``."""
        run, ctrl = self.run, self.run.controller
        p = run.p[k]
        first = int(np.searchsorted(run.t, run.t[k] - TRAIL_S))
        self.trails.set_segments(trail_segments(run.p, k, min(first, k)))
        pairs = neighbour_pairs(p, float(run.r_alpha[k]))
        self.links.set_segments(list(p[pairs]) if len(pairs) else [])
        self.robots.set_offsets(p)
        obstacles = self.obstacle_p[k]
        self.obstacles.set_data(*obstacles.T)
        for n, ring in enumerate(self.obstacle_rings):
            ring.set_center(tuple(obstacles[n // 2]))
        for ring in self.target_ring:
            ring.set_center(tuple(run.target_p[k]))
        self.target.set_data([run.target_p[k, 0]], [run.target_p[k, 1]])
        self.label.set_text(
            f"$t$ = {run.t[k]:.1f} s\n$r_k^\\alpha$ = {run.r_k[k]:.2f} m  ($r_0^\\alpha$ ="
            f" {ctrl['r0_alpha']:g}, $r_1^\\alpha$ = {ctrl['r1_alpha']:g})\n"
            f"$r^\\alpha$ = {run.r_alpha[k]:.2f} m, {len(pairs)} $\\alpha$-links"
        )
        if self.overview is not None:
            cx, cy = p.mean(axis=0).tolist()
            window = (cx - self.half, cx + self.half, cy - self.half, cy + self.half)
            x0, x1, y0, y1 = fit_limits(window, self._ratio(MAIN_BOX))
            _set_limits(self.ax, (x0, x1, y0, y1))
            _inset, box, update = self.overview
            box.set_xy((x0, y0))
            box.set_width(x1 - x0)
            box.set_height(y1 - y0)
            update(k)
        self.canvas.draw()
        rgba = np.asarray(self.canvas.buffer_rgba())
        return rgba[:, :, :3].tobytes()


def _even(size: tuple[int, int]) -> tuple[int, int]:
    """yuv420p halves the chroma planes: both sides must be even."""
    return size[0] - size[0] % 2, size[1] - size[1] % 2


def _encoder(path: Path, size: tuple[int, int], fps: float) -> Generator[None, bytes | None]:
    """imageio-ffmpeg's frame writer, set up for ``path``'s format; ``send(frame)`` each."""
    writer: Generator[None, bytes | None]
    if path.suffix.lower() == ".gif":
        palette = "split[a][b];[a]palettegen=stats_mode=diff[p];[b][p]paletteuse=dither=bayer"
        writer = imageio_ffmpeg.write_frames(
            str(path),
            size,
            fps=fps,
            codec="gif",
            pix_fmt_out="pal8",
            quality=None,
            macro_block_size=1,
            ffmpeg_log_level="error",
            output_params=["-filter_complex", palette],
        )
    else:
        writer = imageio_ffmpeg.write_frames(
            str(path),
            size,
            fps=fps,
            codec="libx264",
            pix_fmt_out="yuv420p",
            quality=7,
            macro_block_size=2,
            ffmpeg_log_level="error",
            output_params=["-movflags", "+faststart"],
        )
    return writer


@dataclass(frozen=True)
class VideoWritten:
    path: Path
    frames: int
    fps: float
    speed: float  # sim seconds per video second

    @property
    def seconds(self) -> float:
        return self.frames / self.fps


def write_video(
    run: RunData,
    path: str | Path,
    options: VideoOptions = VideoOptions(),
    on_frame: Callable[[int, int], None] | None = None,
) -> VideoWritten:
    """Film ``run`` into ``path`` (.mp4 or .gif); ``on_frame(done, total)`` after each frame
    (a progress bar)."""
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise ValueError(f"{path}: a video is .mp4 or .gif")
    if run.n_ticks == 0:
        raise ValueError("the trace has no complete tick to film")
    speed = options.speed_for(float(run.t[-1] - run.t[0]))
    options = VideoOptions(options.fps, speed, _even(options.size), options.view)
    ticks = frame_ticks(run.t, options.fps, speed)
    renderer = FrameRenderer(run, options, speed)
    path.parent.mkdir(parents=True, exist_ok=True)
    encoder = _encoder(path, options.size, options.fps)
    encoder.send(None)  # starts ffmpeg
    try:
        for done, k in enumerate(ticks.tolist(), start=1):
            encoder.send(renderer.frame(k))
            if on_frame is not None:
                on_frame(done, len(ticks))
    finally:
        encoder.close()  # waits for ffmpeg to write the file's end
    return VideoWritten(path, len(ticks), options.fps, speed)
