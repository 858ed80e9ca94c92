"""swarm/analysis/judge.py on hand-built runs: every verdict, and the reason it gives."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from swarm.analysis.judge import Shape, judge, shape_from_json, shape_of
from swarm.analysis.metrics import analyze
from swarm.analysis.stability import rhombus
from swarm.analysis.sweep import with_expected_shape
from tests.unit.test_analysis import make_run, triangle

TICKS = 400  # dt = 1 s: the window is the last 100 ticks, 100 ticks before it


def steady(p: np.ndarray) -> np.ndarray:
    return np.stack([p] * TICKS)


def swinging(p: np.ndarray, amplitude: np.ndarray) -> np.ndarray:
    """Robot 1 moves along x by amplitude(t) sin(t): the links to it stretch and shrink."""
    out = steady(p).copy()
    t = np.arange(TICKS, dtype=float)
    out[:, 1, 0] += amplitude * np.sin(t)
    return out


def verdict(p: np.ndarray, expected: Shape | None = None, **kw: Any) -> tuple[str, str]:
    run = make_run(p, **kw)
    j = judge(run, analyze(run), 100.0, expected)
    return j.verdict, j.reason


def test_a_steady_triangle_is_ok_and_says_so() -> None:
    v, reason = verdict(steady(triangle(20.0)))
    assert v == "ok"
    assert "one formation of 3 robots, 3 links" in reason and "0.000 m RMS" in reason


def test_a_limit_cycle_oscillates_a_growing_swing_diverges_a_decaying_one_is_unjudged() -> None:
    assert verdict(swinging(triangle(20.0), np.full(TICKS, 3.0)))[0] == "oscillates"
    grow = np.concatenate([np.full(TICKS - 50, 1.0), np.full(50, 6.0)])
    assert verdict(swinging(triangle(20.0), grow))[0] == "diverges"
    decay = np.concatenate([np.full(TICKS - 50, 6.0), np.full(50, 0.5)])
    v, reason = verdict(swinging(triangle(20.0), decay))
    assert v == "unjudged" and reason.startswith("not settled")


def test_a_swarm_never_joined_is_unjudged_one_that_came_apart_is_split() -> None:
    apart = np.array([[0.0, 0.0], [20.0, 0.0], [200.0, 0.0]])
    v, reason = verdict(steady(apart))
    assert v == "unjudged" and reason.startswith("disconnected: 2 alpha-components")
    broke = steady(triangle(20.0)).copy()
    broke[TICKS - 100 :] = apart
    assert verdict(broke)[0] == "split"


def test_no_free_space_tick_is_too_short() -> None:
    sensed = np.ones((TICKS, 3), dtype=np.int64)
    v, reason = verdict(steady(triangle(20.0)), sensed=sensed)
    assert v == "unjudged" and reason.startswith("too short or among obstacles")


def test_a_collision_anywhere_collides() -> None:
    p = steady(triangle(20.0)).copy()
    p[10, 1] = p[10, 0] + [0.5, 0.0]
    assert verdict(p)[0] == "collides"


def test_another_shape_at_rest_is_unjudged_but_a_shaken_one_still_fails() -> None:
    """The prediction linearises a rhombus (5 links); a triangle at rest is another shape,
    an oscillating triangle still a failure of the formation."""
    expected = shape_of(rhombus(20.0), 30.0)
    v, reason = verdict(steady(triangle(20.0)), expected)
    assert v == "unjudged" and reason.startswith("another shape: the window holds 3 robots")
    assert verdict(swinging(triangle(20.0), np.full(TICKS, 3.0)), expected)[0] == "oscillates"
    same = shape_of(triangle(20.0) + 5.0, 30.0)
    assert verdict(steady(triangle(20.0)), same)[0] == "ok"


def test_the_sweep_applies_the_shape_afterwards_as_the_judge_would() -> None:
    run = make_run(steady(triangle(20.0)))
    row = judge(run, analyze(run), 100.0).to_json()
    assert shape_from_json(row["window_shape"]) == shape_of(triangle(20.0), 30.0)
    expected = shape_of(rhombus(20.0), 30.0)
    late = with_expected_shape(row, expected)
    direct = judge(run, analyze(run), 100.0, expected)
    assert (late["verdict"], late["reason"]) == (direct.verdict, direct.reason)
    assert with_expected_shape(row, shape_of(triangle(20.0), 30.0)) == row


@pytest.mark.parametrize("n", [2, 3, 4, 7])
def test_shapes_tell_the_reference_formations_apart(n: int) -> None:
    from swarm.analysis.stability import hexagon

    shapes = {
        2: np.array([[0.0, 0.0], [20.0, 0.0]]),
        3: triangle(20.0),
        4: rhombus(20.0),
        7: hexagon(20.0),
    }
    mine = shape_of(shapes[n], 30.0)
    assert [mine.matches(shape_of(p, 30.0)) for p in shapes.values()].count(True) == 1
