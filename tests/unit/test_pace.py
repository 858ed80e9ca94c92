"""A realtime world's lateness: the ticks it ran late, its largest lag, the speed reached."""

from __future__ import annotations

import pytest

from world.node import Pace


def test_a_realtime_world_counts_its_late_ticks_and_the_speed_it_reached() -> None:
    # Issue 29: tick k is due at start + k dt / speed; one starting more than a tick period
    # after that is late. Hand-computed: dt 0.01 s at speed 20 is a period of 0.5 ms.
    pace = Pace(period=0.0005, started=100.0)
    pace.tick(100.0, due=100.0)  # on time
    pace.tick(100.0004, due=100.0005)  # early by a little: on time
    pace.tick(100.0030, due=100.0010)  # 2 ms behind: late
    pace.tick(100.0040, due=100.0015)  # 2.5 ms behind: late, the largest lag
    assert (pace.ticks, pace.late) == (4, 2)
    assert pace.max_lag == pytest.approx(0.0025)
    # 3 periods of sim (0.03 s) in 4 ms of wall: speed 7.5 of the 20 asked
    assert pace.achieved_speed(20.0) == pytest.approx(7.5)
    assert pace.summary(20.0) == (
        "realtime: speed 7.5 reached of 20 requested; 2 of 4 ticks late (50 %), "
        "largest lag 0.0025 s"
    )
