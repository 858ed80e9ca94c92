"""The neighbour channel (docs/latency.md, "The neighbour channel"): what robot i holds of robot j.

Layers: the spec language (link keys, blackouts, the range rules) and its one-line errors
through the real CLI; the draws of the (i, j) links, the blackouts and the range rules as
pure functions (a block of links = each link alone, bit for bit, and the link id stable);
what the receiving end holds (delay, the tick-0 knowledge, max_age); the force with per-row
views and a heard mask; the reference under the channel, pinned against hand-computed loops;
and one robot at a time (each with its own links) equal to the reference over drawn cases.
"""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarm.channel.model import (
    FIRST_MESSAGE,
    NetworkModel,
    blackout_ticks,
    link_distances,
    neighbour_link_id,
    network_model,
    range_loss_probability,
)
from swarm.channel.neighbours import (
    HeardState,
    NeighbourDecisions,
    NeighbourLinks,
    NeighbourTable,
    NeighbourTicks,
)
from swarm.config.channel import (
    Blackout,
    LinearRangeLoss,
    LinkKey,
    LinkSpec,
    LogDistanceLoss,
    Quantity,
    SpecError,
    parse_latency,
    parse_link_key,
    parse_range_loss,
    parse_spec,
)
from swarm.config.scenario import Scenario, validate_scenario
from swarm.equations.adaptation import Adaptation, adapt
from swarm.equations.controller import command_step, repulsion_step
from swarm.equations.forces import NeighbourView, ObstacleForce, neighbour_force
from swarm.equations.world_model import WorldModel, sensed_by
from swarm.sim.reference import TickRecord, close_loop, simulate
from swarm.wire.messages import Header, Sensing, State, decode, encode
from world.messages import sensing_robots

# Six robots near three obstacles (one moving), as in tests/unit/test_network.py: they sense,
# shrink and link within 100 ticks; robots 4 and 5 start 26 and 13 m from robot 0.
BASE = {
    "sim": {"dt": 0.05},
    "robots": {"positions": [[0, 0], [12, 3], [5, 14], [-9, 8], [20, 20], [-5, -12]]},
    "obstacles": [
        {"position": [18, 8]},
        {"position": [-14, -3]},
        {"waypoints": [[0, 30, -20], [10, -30, 20]]},
    ],
    "target": {"position": [300, 200], "velocity": [0.3, -0.2]},
}


def scenario_with(network: dict[str, object] | None = None) -> Scenario:
    data = dict(BASE)
    if network is not None:
        data["network"] = network
    return validate_scenario(data)


def same_bits(a: np.ndarray | float, b: np.ndarray | float) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def records_of(scenario: Scenario, ticks: int) -> list[TickRecord]:
    return list(simulate(scenario, n_ticks=ticks))


# -- the spec ------------------------------------------------------------------------------


def test_link_keys_address_every_link_a_robot_or_a_pair() -> None:
    assert parse_link_key("neighbour") == LinkKey("neighbour")
    assert parse_link_key("neighbour@3") == LinkKey("neighbour", 3)
    assert parse_link_key(" neighbour@3:12 ") == LinkKey("neighbour", 3, 12)
    assert str(parse_link_key("neighbour@3:12")) == "neighbour@3:12"
    assert parse_link_key("state@2").robots == (2,)
    assert parse_latency("neighbour@1:0=5ticks") == (
        "neighbour@1:0",
        LinkSpec(Quantity(5.0, "ticks")),
    )
    for key, reason in (
        ("neighbour@1:1", "no link to itself"),
        ("state@1:0", "only the neighbour channel"),
        ("neighbour@1:x", "bad robot"),
        ("neighbour@:2", "bad robot"),
        ("neighbor", "unknown channel"),
    ):
        with pytest.raises(SpecError, match=reason):
            parse_link_key(key)


def test_the_most_specific_neighbour_key_wins() -> None:
    links = {"neighbour": "1tick", "neighbour@2": "2ticks", "neighbour@2:0": "3ticks"}
    specs = NetworkModel.build(links, 4, 0.01).neighbour
    assert specs.spec(1, 0).delay.value == 1.0 and specs.spec(0, 2).delay.value == 1.0
    assert specs.spec(2, 1).delay.value == 2.0 and specs.spec(2, 3).delay.value == 2.0
    assert specs.spec(2, 0).delay.value == 3.0
    only_pair = NetworkModel.build({"neighbour@2:0": "3ticks"}, 4, 0.01).neighbour
    assert only_pair.spec(0, 2).perfect and only_pair.spec(2, 0).delay.value == 3.0


GOOD_BLACKOUTS = {
    "blackout=0.05/s:2s": Blackout(0.05, "s", Quantity(2.0, "s")),
    "blackout=0.01/tick:5ticks:fixed": Blackout(0.01, "ticks", Quantity(5.0, "ticks"), "fixed"),
    "10ticks, blackout = 1/s : 300ms : exp , loss=1%": Blackout(1.0, "s", Quantity(0.3, "s")),
    "blackout=0/s:1s": Blackout(0.0, "s", Quantity(1.0, "s")),
}


@pytest.mark.parametrize("text", GOOD_BLACKOUTS)
def test_blackout_terms_parse(text: str) -> None:
    got = parse_spec(text).blackout
    want = GOOD_BLACKOUTS[text]
    assert got is not None and (got.rate, got.rate_unit, got.length) == (
        want.rate,
        want.rate_unit,
        want.length,
    )
    assert got.duration.unit == want.duration.unit
    assert math.isclose(got.duration.value, want.duration.value)
    assert not parse_spec(text).perfect


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("blackout=0.05:2s", "bad blackout rate"),
        ("blackout=0.05/min:2s", "bad blackout rate"),
        ("blackout=0.05/s", "expected RATE/s:DURATION"),
        ("blackout=0.05/s:0s", "must be more than 0"),
        ("blackout=0.05/s:2", "needs a unit"),
        ("blackout=0.05/s:2s:weibull", "unknown blackout length"),
        ("blackout=1/s:1s,blackout=2/s:1s", "blackout is given twice"),
        ("blackouts=1/s:1s", "bad item"),
        ("blackout=1e999/s:1s", "not finite"),
    ],
)
def test_bad_blackout_terms_say_why(text: str, reason: str) -> None:
    with pytest.raises(SpecError, match=reason):
        parse_spec(text)


def test_range_loss_models_parse_and_bad_ones_say_why() -> None:
    assert parse_range_loss("linear:20:30") == LinearRangeLoss(20.0, 30.0)
    assert parse_range_loss("linear:0m:30m") == LinearRangeLoss(0.0, 30.0)
    assert parse_range_loss("logdistance:25:2.7:6dB") == LogDistanceLoss(25.0, 2.7, 6.0)
    for text, reason in (
        ("linear:30:20", "beyond the start"),
        ("linear:20", "expected linear:START:END"),
        ("linear:-1:20", "bad start distance"),
        ("logdistance:0:2:4", "must be a finite number > 0"),
        ("logdistance:25:2", "logdistance:D50:N:SIGMA"),
        ("friis:25", "bad range loss"),
    ):
        with pytest.raises(SpecError, match=reason):
            parse_range_loss(text)


def test_the_network_table_takes_the_neighbour_channel_and_checks_it() -> None:
    scenario = scenario_with(
        {
            "neighbour": "5ticks",
            "neighbour@1:0": "blackout=1/s:1s",
            "comm_range": 30,
            "range_loss": "linear:20:30",
            "max_age": 0.5,
        }
    )
    model = network_model(scenario)
    assert model.neighbours_modelled and model.active and model.ranged
    assert model.comm_range == 30.0 and model.max_age_ticks == 10
    assert model.range_loss == LinearRangeLoss(20.0, 30.0)
    for network, reason in (
        ({"neighbour@6:0": "1tick"}, "robot 6 is not in this run of 6 robots"),
        ({"neighbour@0:6": "1tick"}, "robot 6 is not in this run of 6 robots"),
        ({"neighbour@2:2": "1tick"}, "no link to itself"),
        ({"comm_range": -1.0}, "greater than 0"),
        ({"comm_range": "30m"}, "valid number"),
        ({"max_age": 0}, "greater than 0"),
        ({"range_loss": "linear:3"}, "expected linear:START:END"),
        ({"neighbours": "1tick"}, "unknown key"),
    ):
        with pytest.raises(Exception, match=reason):
            scenario_with(network)
    # perfect channels everywhere, neighbour channel off: the fast path
    assert not network_model(scenario_with({"state": "none"})).active


def _swarm(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "swarm.cli", *args]
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--latency", "neighbour@1:1=5ticks"], "--latency: neighbour@1:1=5ticks: "),
        (["--latency", "neighbour=blackout=1/s"], "expected RATE/s:DURATION"),
        (["--latency", "neighbour@9=1tick"], "robot 9 is not in this run of 4"),
        (["--set", "network.range_loss=linear:9:3"], "beyond the start"),
        (["--set", "network.max_age=-1"], "network.max_age"),
    ],
)
def test_bad_neighbour_flags_through_the_real_cli_are_one_line_and_exit_2(
    flags: list[str], message: str, tmp_path: Path
) -> None:
    done = _swarm("simulate", "paper-fig5", "--duration", "0.1", *flags, cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and message in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


# -- the draws -----------------------------------------------------------------------------

MIXED = {
    "neighbour": "2ticks+-2ticks:normal,loss=ge:0.1/0.3/2%/80%,blackout=3/s:4ticks",
    "neighbour@2": "3ticks+-2ticks:exp,blackout=0.05/tick:3ticks:fixed",
    "neighbour@2:4": "none",
    "neighbour@0:5": "loss=30%",
}


def _all_links(n: int) -> tuple[np.ndarray, np.ndarray]:
    receiver, sender = np.divmod(np.arange(n * n), n)
    keep = receiver != sender
    return receiver[keep], sender[keep]


def test_neighbour_decisions_for_all_links_equal_each_link_alone_bit_for_bit() -> None:
    n = 6
    model = NetworkModel.build(MIXED, n, 0.01, seed=99, range_loss="logdistance:20:2.5:5")
    receiver, sender = _all_links(n)
    everyone = model.neighbour_link(receiver, sender)
    alone = [
        model.neighbour_link(receiver[k : k + 1], sender[k : k + 1])
        for k in range(receiver.shape[0])
    ]
    rng = np.random.default_rng(1)
    lost = 0
    for tick in range(300):
        distance = rng.uniform(0.0, 40.0, receiver.shape[0])
        d = everyone.decide(tick, distance=distance)
        lost += int(d.lost.sum())
        for k, link in enumerate(alone):
            mine = link.decide(tick, distance=distance[k : k + 1])
            assert mine.lost[0] == d.lost[k]
            assert mine.delay_ticks[0] == d.delay_ticks[k]
            assert same_bits(mine.delay_s[0], d.delay_s[k])
    assert 0 < lost < 300 * receiver.shape[0]


def test_a_links_id_and_so_its_draws_do_not_depend_on_the_number_of_robots() -> None:
    assert neighbour_link_id(np.array([3]), np.array([7])).tolist() == [(3 << 32) | 7]
    small = NetworkModel.build({"neighbour": "5ticks+-5ticks,loss=20%"}, 4, 0.01, seed=3)
    large = NetworkModel.build({"neighbour": "5ticks+-5ticks,loss=20%"}, 40, 0.01, seed=3)
    pair = (np.array([1]), np.array([3]))
    a, b = small.neighbour_link(*pair), large.neighbour_link(*pair)
    flipped = small.neighbour_link(np.array([3]), np.array([1]))
    same = differ = 0
    for tick in range(200):
        x, y, z = a.decide(tick), b.decide(tick), flipped.decide(tick)
        assert (x.lost[0], x.delay_ticks[0]) == (y.lost[0], y.delay_ticks[0])
        same += 1
        differ += (x.lost[0], x.delay_ticks[0]) != (z.lost[0], z.delay_ticks[0])
    assert same == 200 and differ > 50  # (1, 3) and (3, 1) are two links


def test_adding_the_new_terms_moved_no_draw_of_the_old_ones() -> None:
    """A spec without a blackout decides as it did: the new draw indices are apart."""
    model = NetworkModel.build({"state": "5ticks+-5ticks:normal,loss=ge:0.2/0.3"}, 3, 0.01, 7)
    with_blackout = NetworkModel.build(
        {"state": "5ticks+-5ticks:normal,loss=ge:0.2/0.3,blackout=0/s:1s"}, 3, 0.01, 7
    )
    a, b = model.link("state", [0, 1, 2]), with_blackout.link("state", [0, 1, 2])
    for tick in range(300):
        x, y = a.decide(tick), b.decide(tick)
        assert x.lost.tolist() == y.lost.tolist() and same_bits(x.delay_s, y.delay_s)


def _down_ticks(spec: str, ticks: int, links: int, dt: float = 0.01) -> np.ndarray:
    model = NetworkModel.build({"command": spec}, links, dt, seed=11)
    link = model.link("command", np.arange(links))
    return np.array([link.decide(k).lost for k in range(ticks)])


def _runs(column: np.ndarray) -> list[int]:
    """Lengths of the runs of True in a boolean column, but one the column's end cuts."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], column.astype(int), [0]])))
    runs = (edges[1::2] - edges[::2]).tolist()
    return runs[:-1] if column[-1] else runs


def test_a_fixed_blackout_drops_exactly_its_length_at_the_renewal_rate() -> None:
    ticks, links, length = 20_000, 8, 25
    down = _down_ticks("blackout=2/s:0.25s:fixed", ticks, links)
    runs = [r for i in range(links) for r in _runs(down[:, i])]
    # Two outages can follow back to back (an onset the very tick after one ends), so
    # runs are whole multiples of the length, and most are exactly one.
    assert runs and all(r % length == 0 for r in runs)
    assert sum(r == length for r in runs) > 0.9 * len(runs)
    # Up ticks end with probability p each; an outage lasts L ticks: a renewal process whose
    # down fraction is L / (L + (1 - p) / p).
    p = -math.expm1(-2.0 * 0.01)
    fraction = length / (length + (1 - p) / p)
    cycles = ticks * links / (length + 1 / p)
    sigma = fraction * math.sqrt(2.0 / cycles)  # outage counts ~ Poisson (generous)
    assert abs(down.mean() - fraction) < 4.5 * sigma, (down.mean(), fraction)


def test_exponential_blackouts_last_their_mean_and_the_rounding_keeps_one_tick() -> None:
    down = _down_ticks("blackout=1/s:10ticks", 40_000, 4)
    runs = [r for i in range(4) for r in _runs(down[:, i])]
    assert len(runs) > 1000
    # the mean of rounded exponentials of mean 10 (at least 1), with back-to-back merges rare
    assert abs(np.mean(runs) - 10.0) < 5 * 10.0 / math.sqrt(len(runs)) + 0.2
    blackout = Blackout(1.0, "s", Quantity(0.001, "s"))
    assert blackout_ticks(blackout, np.array([0.0, 0.5, 0.999]), 0.01).tolist() == [1, 1, 1]
    assert not _down_ticks("blackout=0/s:1s", 500, 3).any()  # rate 0: never down


def test_blackouts_are_usable_on_every_channel_and_differ_by_link() -> None:
    for channel in ("state", "repulsion", "rk", "command"):
        model = NetworkModel.build({channel: "blackout=5/s:10ticks"}, 3, 0.01, seed=2)
        link = model.link(channel, [0, 1, 2])
        down = np.array([link.decide(k).lost for k in range(2000)])
        assert 0.2 < down.mean() < 0.5, channel
        assert not np.array_equal(down[:, 0], down[:, 1]), channel


def test_the_range_rules_lose_by_the_sending_distance() -> None:
    d = np.array([0.0, 10.0, 20.0, 25.0, 30.0, 50.0])
    linear = range_loss_probability(LinearRangeLoss(10.0, 30.0), d)
    assert linear.tolist() == [0.0, 0.0, 0.5, 0.75, 1.0, 1.0]
    log = range_loss_probability(LogDistanceLoss(20.0, 3.0, 6.0), d)
    assert log[0] == 0.0 and log[2] == 0.5 and np.all(np.diff(log[1:]) > 0)
    # 10 m, 3 dB per doubling...: Phi(30 log10(0.5) / 6) = Phi(-1.505) = 0.0662
    assert math.isclose(log[1], 0.5 * (1 + math.erf(30 * math.log10(0.5) / 6 / math.sqrt(2))))
    assert math.isclose(log[1], 0.06615, abs_tol=1e-4)
    # comm_range: exactly beyond it; range loss: at the drawn rate
    n = 4000  # links (0, j): each its own draws
    model = NetworkModel.build({}, n + 1, 0.01, seed=5, comm_range=25.0, range_loss="linear:10:30")
    link = model.neighbour_link(np.zeros(n, dtype=np.int64), np.arange(1, n + 1))
    assert not link.perfect
    cases = ((5.0, 0.0), (20.0, 0.5), (25.0, 0.75), (25.001, 1.0))
    for tick, (distance, rate) in enumerate(cases):
        lost = link.decide(tick, distance=np.full(n, distance)).lost.mean()
        assert abs(lost - rate) < 4.5 * math.sqrt(rate * (1 - rate) / n) + 1e-12, distance
    with pytest.raises(ValueError, match="distance"):
        link.decide(len(cases))


def test_link_distances_of_a_block_equal_each_link_alone() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(-50, 50, (9, 2))
    receiver, sender = _all_links(9)
    block = link_distances(p, receiver, sender)
    for k in range(receiver.shape[0]):
        assert same_bits(
            link_distances(p, receiver[k : k + 1], sender[k : k + 1]), block[k : k + 1]
        )
    assert np.allclose(block, np.linalg.norm(p[receiver] - p[sender], axis=1))


# -- what a receiver holds -------------------------------------------------------------------


def _walk(n: int, ticks: int, seed: int = 0, spread: float = 20.0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, spread, (n, 2))
    return [
        p + 0.5 * k * np.array([1.0, -0.5]) * (np.arange(n)[:, None] - n / 2) for k in range(ticks)
    ]


def test_a_constant_delay_holds_tick_k_minus_d_and_tick_0_before() -> None:
    model = NetworkModel.build({"neighbour": "4ticks"}, 3, 0.01)
    links = NeighbourLinks(model, [0, 1, 2])
    walk = _walk(3, 30)
    for k, p in enumerate(walk):
        v = p * 0.1
        hold = links.step(k, p, v)
        want = max(k - 4, 0)
        for i in range(3):
            for j in range(3):
                if i == j:
                    assert hold.source[i, j] == k and not hold.heard[i, j]
                    assert same_bits(hold.p[i, j], p[i])
                else:
                    assert hold.source[i, j] == want and hold.heard[i, j]
                    assert same_bits(hold.p[i, j], walk[want][j])
                    assert same_bits(hold.v[i, j], walk[want][j] * 0.1)


def test_out_of_range_at_tick_0_is_never_heard_until_a_message_arrives() -> None:
    # robots 0 and 1 start 5 m apart, robot 2 starts 40 m away and walks in at 1 m per tick
    p0 = np.array([[0.0, 0.0], [5.0, 0.0], [40.0, 0.0]])
    model = NetworkModel.build({"neighbour": "2ticks"}, 3, 0.01, comm_range=30.0)
    links = NeighbourLinks(model, [0, 1, 2])
    for k in range(20):
        p = p0 - np.array([[0.0, 0.0], [0.0, 0.0], [float(k), 0.0]])
        hold = links.step(k, p, np.zeros((3, 2)))
        # robot 2 is within 30 m of robot 0 from tick 10 on; its message arrives 2 ticks later
        assert hold.heard[0, 2] == (k >= 12), k
        assert hold.heard[0, 1] and hold.heard[1, 0]  # known from tick 0, then heard
        if k >= 12:
            assert hold.source[0, 2] == k - 2 and hold.p[0, 2, 0] == 40.0 - (k - 2)


def test_a_state_older_than_max_age_is_no_neighbour_and_the_boundary_is_exact() -> None:
    # 3 ticks of delay, max_age 0.05 s = 5 ticks; robot 1 goes out of range at tick 10
    model = NetworkModel.build({"neighbour": "3ticks"}, 2, 0.01, comm_range=30.0, max_age=0.05)
    links = NeighbourLinks(model, [0, 1])
    heard = []
    for k in range(20):
        gap = 10.0 if k < 10 else 50.0
        hold = links.step(k, np.array([[0.0, 0.0], [gap, 0.0]]), np.zeros((2, 2)))
        heard.append(bool(hold.heard[0, 1]))
        assert hold.source[0, 1] == (k - 3 if 3 <= k <= 12 else 9 if k > 12 else 0)
    # the last message (sent at tick 9) arrives at 12; it is 5 ticks old at 14, 6 at 15
    assert heard == [True] * 15 + [False] * 5


def test_compensation_carries_each_neighbour_forward_by_its_own_age() -> None:
    model = NetworkModel.build(
        {"neighbour": "3ticks", "neighbour@0:2": "1tick"}, 3, 0.01, compensate=True
    )
    links = NeighbourLinks(model, [0])
    walk = _walk(3, 10)
    for k, p in enumerate(walk):
        hold = links.step(k, p, np.ones((3, 2)))
    for j, age in ((1, 3), (2, 1)):
        assert hold.source[0, j] == 9 - age
        assert same_bits(hold.p[0, j], walk[9 - age][j] + np.ones(2) * (age * 0.01))


# -- the force -------------------------------------------------------------------------------


@st.composite
def _views(draw: st.DrawFn) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    n = draw(st.integers(2, 14))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    side = 10.0 * math.sqrt(n) + 5.0
    p = rng.uniform(0, side, (n, 2))
    view_p = p[None] + rng.normal(0.0, draw(st.sampled_from([0.0, 1.0, 8.0])), (n, n, 2))
    view_v = rng.normal(0.0, 1.0, (n, n, 2))
    heard = rng.uniform(size=(n, n)) < draw(st.sampled_from([0.0, 0.5, 0.9, 1.0]))
    return n, p, view_p, view_v, heard, seed


@given(_views(), st.sampled_from([10.0, 20.0, 30.0]))
def test_the_neighbour_force_of_one_row_equals_its_row_of_all_rows(
    views: tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int], r_alpha: float
) -> None:
    n, p, view_p, view_v, heard, seed = views
    ctrl = scenario_with().controller
    v = np.random.default_rng(seed + 1).normal(0, 1, (n, 2))
    rows = np.arange(n)
    k_d = 1.5
    every = neighbour_force(p, v, rows, view_p, view_v, r_alpha, k_d, ctrl, heard)
    for i in range(n):
        one = neighbour_force(
            p[i : i + 1],
            v[i : i + 1],
            slice(i, i + 1),
            view_p[i : i + 1],
            view_v[i : i + 1],
            r_alpha,
            k_d,
            ctrl,
            heard[i : i + 1],
        )
        assert same_bits(one[0], every[i]), i
        # and as a loop over j computes it, to float rounding
        want = np.zeros(2)
        for j in range(n):
            d = float(np.linalg.norm(p[i] - view_p[i, j]))
            if j == i or not heard[i, j] or d > r_alpha:
                continue
            scalar = (ctrl.k_ip_1j / d + k_d) * ctrl.k_ip_1j / d**2 - ctrl.k_ip_2j * (
                d - ctrl.r1_alpha
            )
            want += scalar * (p[i] - view_p[i, j]) / d - ctrl.k_iv_j * (v[i] - view_v[i, j])
        assert np.allclose(one[0], want, rtol=1e-9, atol=1e-9), i


def test_a_shared_view_heard_by_all_is_the_force_without_views() -> None:
    rng = np.random.default_rng(4)
    ctrl = scenario_with().controller
    p, v = rng.uniform(0, 40, (7, 2)), rng.normal(0, 1, (7, 2))
    rows = np.arange(7)
    plain = neighbour_force(p, v, rows, p, v, 30.0, 1.0, ctrl)
    views = neighbour_force(
        p,
        v,
        rows,
        np.broadcast_to(p, (7, 7, 2)),
        np.broadcast_to(v, (7, 7, 2)),
        30.0,
        1.0,
        ctrl,
        np.ones((7, 7), dtype=bool),
    )
    assert same_bits(plain, views) and np.abs(plain).sum() > 0
    deaf = neighbour_force(p, v, rows, p, v, 30.0, 1.0, ctrl, np.zeros((7, 7), dtype=bool))
    assert same_bits(deaf, np.zeros((7, 2)))  # nobody heard: no alpha-link at all


# -- the reference ---------------------------------------------------------------------------


def _by_hand(
    records: list[TickRecord], scenario: Scenario, source: Callable[[int, int, int], int]
) -> list[np.ndarray]:
    """u per tick, each robot on its own state of tick k and robot j's of ``source(k, i, j)``."""
    ctrl, out = scenario.controller, []
    for k, record in enumerate(records):
        obs = record.obs
        n = obs.p.shape[0]
        rep = repulsion_step(obs.p, obs.v, obs.obstacle_p, obs.obstacle_v, obs.sensed, ctrl)
        ad = adapt(rep.magnitude_sum, rep.count, ctrl)
        u = np.empty((n, 2))
        for i in range(n):
            src = [source(k, i, j) for j in range(n)]
            view_p = np.array([records[s].obs.p[j] for j, s in enumerate(src)])[None]
            view_v = np.array([records[s].obs.v[j] for j, s in enumerate(src)])[None]
            heard = (np.arange(n) != i)[None]
            seen = NeighbourView(view_p, view_v, heard)
            force = ObstacleForce(
                rep.force[i : i + 1], rep.magnitude_sum[i : i + 1], rep.count[i : i + 1]
            )
            u[i] = command_step(
                slice(i, i + 1), obs.p, obs.v, obs.target_p, obs.target_v, force, ad, ctrl, seen
            )[0]
        out.append(u)
    return out


def test_a_constant_neighbour_delay_delays_the_others_only() -> None:
    d = 4
    scenario = scenario_with({"neighbour": f"{d}ticks"})
    records = records_of(scenario, 80)
    assert any(r.repulsion.count.sum() > 0 for r in records)  # obstacles are in play
    hand = _by_hand(records, scenario, lambda k, i, j: k if i == j else max(k - d, 0))
    for k, (record, u) in enumerate(zip(records, hand, strict=True)):
        assert same_bits(record.u, u), k
        assert record.held.state.tolist() == [k] * 6  # own state, target, sensing: undelayed
        # eq. 19 reads no delayed value: r_k is that of tick k's own sensing
        truth = close_loop(record.obs, scenario_with())
        assert same_bits(record.adaptation.r_k, truth.adaptation.r_k), k
    # not the state channel's delay, nor the undelayed run
    state = records_of(scenario_with({"state": f"{d}ticks"}), 80)
    plain = records_of(scenario_with(), 80)
    for other in (state, plain):
        assert not same_bits(other[-1].obs.p, records[-1].obs.p)


def test_per_pair_delays_reach_their_own_pair() -> None:
    scenario = scenario_with({"neighbour@2": "3ticks", "neighbour@2:0": "7ticks"})
    records = records_of(scenario, 50)

    def source(k: int, i: int, j: int) -> int:
        if i != 2 or j == 2:
            return k
        return max(k - (7 if j == 0 else 3), 0)

    for k, (record, u) in enumerate(zip(records, _by_hand(records, scenario, source), strict=True)):
        assert same_bits(record.u, u), k


def test_a_perfect_neighbour_channel_is_the_undelayed_run_bit_for_bit() -> None:
    plain = records_of(scenario_with(), 60)
    perfect = records_of(scenario_with({"neighbour": "none", "seed": 3}), 60)
    assert all(r.held is not None and r.held.neighbour is not None for r in perfect)
    for a, b in zip(plain, perfect, strict=True):
        assert same_bits(a.obs.p, b.obs.p) and same_bits(a.u, b.u)


def test_state_and_neighbour_delayed_alike_is_the_state_delay_alone_bit_for_bit() -> None:
    both = records_of(scenario_with({"state": "3ticks", "neighbour": "3ticks"}), 60)
    state = records_of(scenario_with({"state": "3ticks"}), 60)
    assert both[0].held.neighbour is not None and state[0].held.neighbour is None
    for a, b in zip(both, state, strict=True):
        assert same_bits(a.obs.p, b.obs.p) and same_bits(a.u, b.u)
        assert same_bits(a.adaptation.r_k, b.adaptation.r_k)


def test_with_the_neighbour_channel_the_state_channel_delays_the_robots_own_state() -> None:
    """state=3ticks, neighbour=none: own state, target and sensing of k - 3, others of k."""
    d = 3
    scenario = scenario_with({"state": f"{d}ticks", "neighbour": "none"})
    records = records_of(scenario, 60)
    ctrl = scenario.controller
    for k, record in enumerate(records):
        old = records[max(k - d, 0)].obs
        rep = repulsion_step(old.p, old.v, old.obstacle_p, old.obstacle_v, old.sensed, ctrl)
        assert same_bits(record.repulsion.force, rep.force), k
        seen = NeighbourView(
            np.broadcast_to(record.obs.p, (6, 6, 2)),
            np.broadcast_to(record.obs.v, (6, 6, 2)),
            ~np.eye(6, dtype=bool),
        )
        u = command_step(
            np.arange(6),
            old.p,
            old.v,
            old.target_p,
            old.target_v,
            rep,
            record.adaptation,
            ctrl,
            seen,
        )
        assert same_bits(record.u, u), k


def test_an_unheard_robot_exerts_no_force_in_the_run() -> None:
    """comm_range 15 m: some pairs start within it and some beyond (robot 4 is 28 m from
    robot 0); robot i's force is that of the robots it hears, and the run changes."""
    scenario = scenario_with({"comm_range": 15.0})
    records = records_of(scenario, 40)
    ctrl = scenario.controller
    first = records[0].obs.p
    far = np.linalg.norm(first[:, None] - first[None], axis=2) > 15.0
    assert far.any() and (~far & ~np.eye(6, dtype=bool)).any()
    assert records[0].held.neighbour.heard.tolist() == (~far & ~np.eye(6, dtype=bool)).tolist()
    # in the run, the force on each robot is that of the robots it hears only
    for record in records:
        hold = record.held.neighbour
        obs = record.obs
        rep = repulsion_step(obs.p, obs.v, obs.obstacle_p, obs.obstacle_v, obs.sensed, ctrl)
        ad = adapt(rep.magnitude_sum, rep.count, ctrl)
        seen = NeighbourView(hold.p, hold.v, hold.heard)
        u = command_step(
            np.arange(6), obs.p, obs.v, obs.target_p, obs.target_v, rep, ad, ctrl, seen
        )
        assert same_bits(record.u, u)
    plain = records_of(scenario_with(), 40)
    assert not same_bits(plain[-1].obs.p, records[-1].obs.p)


# -- one robot at a time = the reference ------------------------------------------------------


def _wire(message):
    return decode(message.kind, encode(message))


def per_robot_run(scenario: Scenario) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """Every robot on its own: its own state inbox (own state, target, sensing; or the whole
    state without the neighbour channel) and r_k inbox, its own neighbour links fed the true
    state message of each tick, the coordinator's and the world's inboxes per robot; the
    messages through msgpack. Returns (p, r_k, u) per tick."""
    model = network_model(scenario)
    ctrl, dt, n = scenario.controller, scenario.sim.dt, scenario.n_robots
    world = WorldModel(scenario)
    state_in = [model.inbox("state", i, FIRST_MESSAGE) for i in range(n)]
    rk_in = [model.inbox("rk", i, adapt(np.zeros(1), np.zeros(1), ctrl)) for i in range(n)]
    repulsion_in = [model.inbox("repulsion", i, (0.0, 0.0)) for i in range(n)]
    command_in = [model.inbox("command", i, np.zeros(2)) for i in range(n)]
    links = [NeighbourLinks(model, [i]) for i in range(n)] if model.neighbours_modelled else None
    out = []
    for k in range(scenario.n_ticks):
        obs = world.observe()
        header = Header(k, obs.t, "world", 1)
        state_msg = _wire(
            State(header, obs.p, obs.v, obs.target_p, obs.target_v, sensing_robots(obs))
        )
        views, repulsions, sums, counts = [], [], np.zeros(n), np.zeros(n)
        for i in range(n):
            sensing_msg = _wire(Sensing(header, i, *sensed_by(obs, i)))
            _, (state, sensing) = state_in[i].receive(k, (state_msg, sensing_msg))
            age = (k - state.header.tick) * dt
            p, sensed_p, target_p = state.p, sensing.p, state.target_p
            if model.compensate:
                p, sensed_p, target_p = (
                    p + state.v * age,
                    sensed_p + sensing.v * age,
                    target_p + state.target_v * age,
                )
            ones = np.ones((1, sensing.ids.shape[0]))
            rep = repulsion_step(p[i : i + 1], state.v[i : i + 1], sensed_p, sensing.v, ones, ctrl)
            seen = None
            if links is not None:
                hold = links[i].step(k, state_msg.p, state_msg.v)
                seen = NeighbourView(hold.p, hold.v, hold.heard)
            views.append((p, state, target_p, seen))
            repulsions.append(rep)
            _, (sums[i], counts[i]) = repulsion_in[i].receive(
                k, (float(rep.magnitude_sum[0]), float(rep.count[0]))
            )
        adaptation = adapt(sums, counts, ctrl)
        u, applied = np.empty((n, 2)), np.empty((n, 2))
        for i in range(n):
            _, held_rk = rk_in[i].receive(
                k, Adaptation(adaptation.r_k, adaptation.r_alpha, adaptation.k_d)
            )
            p, state, target_p, seen = views[i]
            row = command_step(
                slice(i, i + 1),
                p,
                state.v,
                target_p,
                state.target_v,
                repulsions[i],
                held_rk,
                ctrl,
                seen,
            )
            u[i] = row[0]
            _, applied[i] = command_in[i].receive(k, row[0].copy())
        out.append((obs.p.copy(), adaptation.r_k, u))
        world.advance(applied)
    return out


def assert_per_robot_equals_reference(scenario: Scenario) -> None:
    records = list(simulate(scenario))
    robots = per_robot_run(scenario)
    assert len(records) == len(robots) == scenario.n_ticks
    for k, (record, (p, r_k, u)) in enumerate(zip(records, robots, strict=True)):
        assert same_bits(record.obs.p, p), f"positions differ at tick {k}"
        assert same_bits(record.adaptation.r_k, r_k), f"r_k differs at tick {k}"
        assert same_bits(record.u, u), f"commands differ at tick {k}"


BASE_SIM_SHORT = validate_scenario(BASE | {"sim": {"dt": 0.05, "duration": 6.0}}).sim


def test_one_robot_at_a_time_equals_the_reference_on_a_mixed_channel() -> None:
    network = MIXED | {
        "state": "2ticks+-1tick,loss=10%",
        "rk": "1tick",
        "comm_range": 20.0,
        "range_loss": "linear:10:20",
        "max_age": 0.2,
        "seed": 5,
    }
    scenario = scenario_with(network).model_copy(update={"sim": BASE_SIM_SHORT})
    assert_per_robot_equals_reference(scenario)
    compensated = scenario_with(network | {"compensate": True})
    assert_per_robot_equals_reference(compensated.model_copy(update={"sim": BASE_SIM_SHORT}))


# -- realtime: the links into one robot, message by message ------------------------------------


def test_realtime_decisions_equal_the_lockstep_blocks_and_an_older_state_decides_alike() -> None:
    model = NetworkModel.build(MIXED, 6, 0.01, seed=8, comm_range=25.0, range_loss="linear:10:25")
    walk = _walk(6, 120, seed=2)
    block = NeighbourTicks(model, np.arange(6))
    alone = [NeighbourDecisions(model, i) for i in range(6)]
    decided = {}
    for k, p in enumerate(walk):
        block.step(k, p)
        every = block.line.last
        for i, decisions in enumerate(alone):
            mine = decisions.decide(k, p)
            rows = block.receiver == i
            assert mine.lost.tolist() == every.lost[rows].tolist(), (k, i)
            assert mine.delay_ticks.tolist() == every.delay_ticks[rows].tolist(), (k, i)
            assert same_bits(mine.delay_s, every.delay_s[rows])
            decided[(i, k)] = mine
    # jitter may hand a realtime agent an older state after a newer one
    late = NeighbourDecisions(model, 3)
    late.decide(100, walk[100])
    again = late.decide(40, walk[40])
    assert again.lost.tolist() == decided[(3, 40)].lost.tolist()
    assert same_bits(again.delay_s, decided[(3, 40)].delay_s)


def test_the_realtime_table_holds_what_the_lockstep_links_hold_given_the_same_arrivals() -> None:
    model = NetworkModel.build(
        {"neighbour": "3ticks+-3ticks,loss=20%"}, 5, 0.01, seed=4, comm_range=22.0, max_age=0.04
    )
    walk = _walk(5, 80, seed=7, spread=30.0)
    velocities = [p * 0.01 for p in walk]
    links = NeighbourLinks(model, [2])
    table = NeighbourTable(model, 2, walk[0], velocities[0])
    arrivals: dict[int, list[tuple[int, int]]] = {}
    decisions = NeighbourDecisions(model, 2)
    seen: set[bool] = set()
    for k, p in enumerate(walk):
        d = decisions.decide(k, p)
        for sender, lost, delay in zip(decisions.sender, d.lost, d.delay_ticks, strict=True):
            if not lost:
                arrivals.setdefault(k + int(delay), []).append((int(sender), k))
        # the table gets, at tick k, every message due by then, in any order
        for sender, sent in reversed(arrivals.pop(k, [])):
            table.offer(HeardState(sender, sent, walk[sent][sender], velocities[sent][sender]))
        want = links.step(k, p, velocities[k])
        got = table.hold(k)
        seen.update(want.heard[0, np.arange(5) != 2].tolist())
        assert got.source.tolist() == want.source.tolist(), k
        assert got.heard.tolist() == want.heard.tolist(), k
        others = np.arange(5) != 2
        assert same_bits(got.p[0, others], want.p[0, others]), k
        assert same_bits(got.v[0, others], want.v[0, others]), k
    assert seen == {True, False}  # heard and not (out of range, stale)
    assert not table.offer(HeardState(0, -5, walk[0][0], velocities[0][0]))  # older: kept out
