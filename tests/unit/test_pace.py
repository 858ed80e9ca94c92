"""A realtime run's lateness (issue 29): the ticks it ran late, its largest lag, the speed
reached, as the world counts them and as the analysis reads them from the trace."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.analysis.netstats import lateness, lateness_line, realtime_stats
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


def test_the_analysis_reads_the_lateness_from_the_worlds_state_stamps() -> None:
    # dt 0.01 s at speed 20: a tick every 0.5 ms of wall. Hand-computed: tick 1 on time,
    # tick 2 1.5 ms late (> 0.5 ms), tick 3 2 ms late; 0.03 s of sim in 3.5 ms of wall.
    ms = 1_000_000
    ticks = np.array([3, 0, 1, 2])  # any order: sorted by tick
    stamps = np.array([100 * ms + 3.5 * ms, 100 * ms, 100 * ms + 0.5 * ms, 100 * ms + 2.5 * ms])
    stats = lateness(ticks, stamps.astype(np.int64), dt=0.01, speed=20.0)
    assert stats == {
        "requested_speed": 20.0,
        "achieved_speed": pytest.approx(0.03 / 0.0035),
        "late_ticks": 2,
        "ticks": 4,
        "max_lag_s": pytest.approx(0.002),
    }
    assert lateness_line(stats) == (
        "  realtime              speed 8.57 reached of 20 requested; 2 of 4 ticks late "
        "(50 %), largest lag 0.002 s"
    )
    assert lateness(np.array([0]), np.array([0], dtype=np.int64), 0.01, 20.0) is None


def test_a_lockstep_trace_has_no_lateness() -> None:
    assert realtime_stats([], {"mode": "lockstep", "speed": "1.0", "dt": "0.01"}) is None
