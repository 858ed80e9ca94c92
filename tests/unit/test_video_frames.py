"""The video's pure parts (swarm.analysis.video): which tick each frame shows, the camera's
window and limits, the trails; against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.analysis.video import (
    VideoOptions,
    fit_limits,
    follow_window,
    frame_ticks,
    held_positions,
    trail_segments,
)


def test_frame_ticks_step_by_speed_over_fps() -> None:
    t = np.arange(100) * 0.01  # 100 ticks of 10 ms: 0.00 .. 0.99 s
    # 2 sim s per video s at 10 fps: a frame every 0.2 s of sim -> 0.0, 0.2, ..., 0.8
    assert frame_ticks(t, fps=10, speed=2).tolist() == [0, 20, 40, 60, 80]
    # 0.5 sim s per video s at 20 fps: every 0.025 s, shown from the tick at or before it
    ticks = frame_ticks(t, fps=20, speed=0.5)
    assert ticks[:5].tolist() == [0, 2, 5, 7, 10]
    assert len(ticks) == 40 and ticks[-1] == 97  # 0.975 s: tick 97; 1.0 s was never reached


def test_frame_ticks_of_a_run_that_starts_late_and_has_a_gap() -> None:
    t = np.array([5.0, 5.5, 6.0, 9.0, 9.5])  # a later part: ticks from 5 s, gap 6-9 s
    # a frame every second from 5 s: 5, 6, 7 (held: tick of 6.0), 8 (held), 9
    assert frame_ticks(t, fps=1, speed=1).tolist() == [0, 2, 2, 2, 3]
    assert frame_ticks(np.zeros(0), fps=25, speed=1).tolist() == []


def test_default_speed_fits_the_run_into_twenty_seconds() -> None:
    assert VideoOptions().speed_for(600.0) == pytest.approx(30.0)
    assert VideoOptions(speed=4.0).speed_for(600.0) == 4.0


def test_fit_limits_widens_one_axis_about_the_centre() -> None:
    # 100 m x 10 m into a 9:16 (height:width) box: the height grows to 56.25 m
    assert fit_limits((0, 100, 0, 10), 9 / 16) == pytest.approx((0, 100, -23.125, 33.125))
    # 10 m x 100 m into the same box: the width grows to 177.78 m
    x0, x1, y0, y1 = fit_limits((0, 10, 0, 100), 9 / 16)
    assert (y0, y1) == (0, 100) and x1 - x0 == pytest.approx(100 * 16 / 9)
    assert (x0 + x1) / 2 == pytest.approx(5.0)


def test_follow_window_holds_the_swarm_with_a_margin() -> None:
    # two robots 2 * 10 m apart about their centroid, for 3 ticks: reach 10 m
    p = np.array([[[0.0, 0.0], [20.0, 0.0]]] * 3)
    assert follow_window(p, minimum_half=1.0) == pytest.approx(1.6 * 10 + 5)
    assert follow_window(p, minimum_half=50.0) == 50.0


def test_trail_segments_end_at_the_frame_and_keep_few_points() -> None:
    p = np.stack([np.arange(1000.0)[:, None] * [1.0, 0.0], np.zeros((1000, 2))], axis=1)
    trails = trail_segments(p, last=999, first=400)
    assert len(trails) == 2  # one polyline per robot
    assert trails[0][0].tolist() == [400.0, 0.0] and trails[0][-1].tolist() == [999.0, 0.0]
    assert len(trails[0]) <= 61  # TRAIL_POINTS and the last
    assert trail_segments(p, last=5, first=5)[0].tolist() == [[5.0, 0.0]]


def test_an_unrecorded_obstacle_position_is_held_not_drawn_at_the_origin() -> None:
    nan = float("nan")
    p = np.array([[[nan, nan]], [[1.0, 2.0]], [[nan, nan]], [[3.0, 4.0]]])
    held = held_positions(p)
    assert held[:, 0].tolist() == [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0], [3.0, 4.0]]
    assert np.isnan(p).any()  # the run's own array is left as it was
