"""The channel model (swarm/channel/model.py) and the reference under it (swarm/sim/reference.py).

Layers: the spec parser (and its errors through the real CLI), the counter-based draws and
the delay lines as pure functions, the reference under delay and loss pinned against
functions computed by hand, and the per-node path (the nodes' inboxes, one robot at a time)
bit for bit equal to the reference.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from swarm.channel.model import (
    FIRST_MESSAGE,
    NO_MESSAGE,
    NetworkModel,
    network_model,
    predict_positions,
    uniforms,
)
from swarm.cli import main
from swarm.config.channel import (
    CHANNELS,
    Bernoulli,
    GilbertElliott,
    LinkSpec,
    Quantity,
    SpecError,
    parse_latency,
    parse_spec,
)
from swarm.config.scenario import (
    Scenario,
    ScenarioError,
    load_scenario,
    validate_scenario,
    with_network_flags,
)
from swarm.equations.adaptation import Adaptation, adapt
from swarm.equations.controller import command_step, repulsion_step
from swarm.equations.dynamics import integrate
from swarm.equations.world_model import WorldModel, sensed_by
from swarm.sim.reference import TickRecord, close_loop, simulate
from swarm.wire.messages import Header, Sensing, State, decode, encode
from world.messages import sensing_robots

# Six robots near three obstacles (one moving): they sense, shrink and link within 100 ticks.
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


def same_records(a: list[TickRecord], b: list[TickRecord]) -> bool:
    return len(a) == len(b) and all(
        same_bits(x.obs.p, y.obs.p)
        and same_bits(x.obs.v, y.obs.v)
        and same_bits(x.u, y.u)
        and same_bits(x.repulsion.force, y.repulsion.force)
        and same_bits(x.adaptation.r_k, y.adaptation.r_k)
        for x, y in zip(a, b, strict=True)
    )


# -- the spec ------------------------------------------------------------------------------

GOOD = {
    "50ms+-10ms,loss=2%": LinkSpec(
        Quantity(0.05, "s"), Quantity(0.01, "s"), "uniform", Bernoulli(0.02)
    ),
    "3ticks": LinkSpec(Quantity(3.0, "ticks")),
    "1tick": LinkSpec(Quantity(1.0, "ticks")),
    "20ms+-5ms:normal": LinkSpec(Quantity(0.02, "s"), Quantity(0.005, "s"), "normal"),
    "10ms+-10ms:exp": LinkSpec(Quantity(0.01, "s"), Quantity(0.01, "s"), "exp"),
    "loss=ge:0.05/0.5": LinkSpec(loss=GilbertElliott(0.05, 0.5)),
    "loss=ge:5%/50%/1%/90%": LinkSpec(loss=GilbertElliott(0.05, 0.5, 0.01, 0.9)),
    " 0.2s ± 2ticks , loss=0.1 ": LinkSpec(
        Quantity(0.2, "s"), Quantity(2.0, "ticks"), "uniform", Bernoulli(0.1)
    ),
    "loss=0.5,1e1ms": LinkSpec(Quantity(0.01, "s"), loss=Bernoulli(0.5)),
    "none": LinkSpec(),
    "0": LinkSpec(),
}


@pytest.mark.parametrize("text", GOOD)
def test_good_specs_parse(text: str) -> None:
    spec = parse_spec(text)
    expected = GOOD[text]
    assert spec.distribution == expected.distribution and spec.loss == expected.loss
    for got, want in ((spec.delay, expected.delay), (spec.jitter, expected.jitter)):
        assert got.unit == want.unit or want.value == 0.0
        assert math.isclose(got.value, want.value, rel_tol=1e-12)


BAD = {
    "": "empty spec",
    "5": "needs a unit",
    "5tix": "bad delay",
    "-5ms": "bad delay",
    "5ms+-": "bad jitter",
    "5ms:normal": "needs a jitter",
    "5ms+-1ms:cauchy": "unknown jitter distribution",
    "loss=120%": "outside 0..1",
    "loss=-0.1": "bad loss",
    "loss=abc": "bad loss",
    "loss=ge:0.1": "Gilbert-Elliott",
    "loss=ge:0.1/0.2/0.3": "Gilbert-Elliott",
    "loss=ge:0.1/2": "outside 0..1",
    "lossy=0.1": "bad item",
    "5ms,6ms": "delay is given twice",
    "loss=1%,loss=2%": "loss is given twice",
    "5ms,,loss=1%": "empty item",
    "1e999ms": "not finite",
}


@pytest.mark.parametrize("text", BAD)
def test_bad_specs_say_why(text: str) -> None:
    with pytest.raises(SpecError, match=BAD[text]):
        parse_spec(text)


def test_latency_flags_name_a_link() -> None:
    assert parse_latency("state@3=5ticks") == ("state@3", LinkSpec(Quantity(5.0, "ticks")))
    assert parse_latency("rk=none") == ("rk", LinkSpec())
    for text, reason in (
        ("state", "expected CHANNEL=SPEC"),
        ("sensing=5ms", "unknown channel"),
        ("state@x=5ms", "bad robot"),
        ("state@-1=5ms", "bad robot"),
    ):
        with pytest.raises(SpecError, match=reason):
            parse_latency(text)


def _swarm(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    swarm = Path(sys.executable).with_name("swarm")
    return subprocess.run([str(swarm), *args], capture_output=True, text=True, timeout=60, cwd=cwd)


def test_a_bad_latency_flag_through_the_real_cli_is_one_line_and_exit_2(tmp_path: Path) -> None:
    result = _swarm("simulate", "paper-fig5", "--latency", "state=50ms+-10mz", cwd=tmp_path)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    [line] = result.stderr.splitlines()
    assert line.startswith("swarm: error: --latency: state=50ms+-10mz: bad jitter '10mz'")
    assert not list(tmp_path.iterdir())  # nothing was run or written


@pytest.mark.parametrize(
    ("flags", "names"),
    [
        (["--latency", "state=5tix"], "--latency: state=5tix: bad delay"),
        (["--latency", "command=loss=ge:1"], "--latency: command=loss=ge:1: bad loss"),
        (["--latency", "rk@4=1tick"], "--latency: rk@4=1tick: robot 4 is not in this run of 4"),
        (["--latency", "state=1ms", "--latency", "wifi=1ms"], "--latency: wifi=1ms: unknown"),
        (["--seed", "-1"], "--seed: -1: expected an integer"),
        (["--seed", "x"], "argument --seed: invalid int value"),
        (["--set", "network.state=5tix"], "paper-fig5: network: state = '5tix': bad delay"),
        (["--set", "network.wifi=5ms"], "paper-fig5: network: wifi: unknown key"),
        (["--set", "network.seed=1.5"], "--set: network.seed=1.5: Input should be"),
        (["--set", "network.state=5"], "network: state: expected a spec string, got int"),
    ],
)
def test_bad_network_flags_are_one_line_naming_the_flag(
    flags: list[str], names: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    try:
        status = main(["simulate", "paper-fig5", "-o", str(tmp_path / "x.mcap"), *flags])
    except SystemExit as exc:  # argparse's own usage errors
        status = exc.code
    assert status == 2
    assert not (tmp_path / "x.mcap").exists()
    [line] = capsys.readouterr().err.splitlines()
    assert names in line


def test_a_network_table_in_toml_loads_and_round_trips(tmp_path: Path) -> None:
    text = (Path(__file__).parents[2] / "swarm/config/scenarios/paper-fig5.toml").read_text()
    path = tmp_path / "net.toml"
    path.write_text(
        text + '\n[network]\nseed = 7\ncompensate = true\nstate = "50ms+-10ms,loss=2%"\n'
        '"state@3" = "5ticks"\nrk = "loss=ge:0.05/0.5"\n'
    )
    scenario = load_scenario(str(path)).scenario
    assert scenario.network.seed == 7 and scenario.network.compensate
    assert scenario.network.links == {
        "rk": "loss=ge:0.05/0.5", "state": "50ms+-10ms,loss=2%", "state@3": "5ticks",
    }  # fmt: skip
    model = network_model(scenario)
    assert model.specs["state"][3] == LinkSpec(Quantity(5.0, "ticks"))  # replaces the channel's
    assert model.specs["state"][0].loss == Bernoulli(0.02)
    assert model.specs["command"] == (LinkSpec(),) * 4
    # The nodes receive the scenario as JSON (world/config): it must validate back the same.
    assert validate_scenario(scenario.model_dump(mode="json")) == scenario
    # Flags replace single keys and keep the rest.
    flagged = with_network_flags(load_scenario(str(path)), ["state=1tick"], seed=9).scenario
    assert flagged.network.links["state"] == "1tick"
    assert flagged.network.links["state@3"] == "5ticks" and flagged.network.seed == 9


def test_a_bad_network_table_names_the_file_and_the_key(tmp_path: Path) -> None:
    text = (Path(__file__).parents[2] / "swarm/config/scenarios/paper-fig5.toml").read_text()
    path = tmp_path / "bad.toml"
    path.write_text(text + '\n[network]\n"state@9" = "1tick"\n')
    with pytest.raises(ScenarioError, match=r"bad\.toml: .*state@9: robot 9 is not in this run"):
        load_scenario(str(path))


# -- the draws -------------------------------------------------------------------------------


def test_draws_are_uniform_pure_and_the_same_for_a_block_or_one_robot() -> None:
    robots = np.arange(64)
    block = uniforms(12345, 2, robots, 777, 3)
    for r in robots.tolist():
        assert same_bits(uniforms(12345, 2, np.array([r]), 777, 3), block[r : r + 1])
    assert same_bits(uniforms(12345, 2, robots, 777, 3), block)  # no hidden state
    for other in ((12346, 2, 777, 3), (12345, 1, 777, 3), (12345, 2, 778, 3), (12345, 2, 777, 4)):
        seed, channel, tick, draw = other
        assert not np.array_equal(uniforms(seed, channel, robots, tick, draw), block)
    many = uniforms(0, 0, np.arange(200_000), 0, 0)
    assert many.min() >= 0.0 and many.max() < 1.0
    assert abs(many.mean() - 0.5) < 5 * math.sqrt(1 / 12 / many.size)
    counts = np.bincount((many * 10).astype(int), minlength=10)
    assert np.all(np.abs(counts - many.size / 10) < 5 * math.sqrt(many.size / 10))


MIXED = {
    "state": "20ms+-30ms:normal,loss=ge:0.1/0.3/2%/80%",
    "state@2": "3ticks+-2ticks:exp",
    "state@5": "none",
    "repulsion": "10ms+-10ms,loss=10%",
    "rk": "2ticks,loss=ge:0.2/0.2",
    "command": "40ms+-20ms:exp,loss=5%",
}


@pytest.mark.parametrize("channel", CHANNELS)
def test_decisions_for_all_robots_equal_each_robot_alone_bit_for_bit(channel: str) -> None:
    model = NetworkModel.build(MIXED, 6, 0.01, seed=99)
    everyone = model.link(channel, np.arange(6))
    alone = [model.link(channel, [r]) for r in range(6)]
    for tick in range(300):
        d = everyone.decide(tick)
        for r, link in enumerate(alone):
            mine = link.decide(tick)
            assert mine.lost[0] == d.lost[r]
            assert mine.delay_ticks[0] == d.delay_ticks[r]
            assert same_bits(mine.delay_s[0], d.delay_s[r])


def test_delays_round_to_the_nearest_tick_and_jitter_has_its_distribution() -> None:
    dt = 0.01
    for text, ticks in (("50ms", 5), ("70ms", 7), ("5ms", 1), ("4.9ms", 0), ("2ticks", 2)):
        link = NetworkModel.build({"state": text}, 1, dt).link("state", [0])
        assert link.decide(0).delay_ticks.tolist() == [ticks], text
    n = 20_000

    def delays(spec: str) -> tuple[np.ndarray, np.ndarray]:
        link = NetworkModel.build({"state": spec}, n, dt, seed=5).link("state", np.arange(n))
        d = link.decide(0)
        return d.delay_s, d.delay_ticks

    s, t = delays("50ms+-10ms")
    assert s.min() >= 0.04 and s.max() <= 0.06 and set(t.tolist()) == {4, 5, 6}
    assert abs(s.mean() - 0.05) < 5 * 0.01 / math.sqrt(3 * n)
    s, _ = delays("100ms+-10ms:normal")
    assert abs(s.mean() - 0.1) < 5 * 0.01 / math.sqrt(n)
    assert abs(s.std() - 0.01) < 0.0005
    s, _ = delays("10ms+-20ms:exp")
    assert s.min() >= 0.01 and abs(s.mean() - 0.03) < 5 * 0.02 / math.sqrt(n)
    s, t = delays("10ms+-20ms:normal")  # clipped at zero, never negative
    assert s.min() == 0.0 and t.min() == 0


# -- loss rates ----------------------------------------------------------------------------


def _loss_fraction(spec: str, ticks: int, robots: int) -> tuple[float, np.ndarray]:
    link = NetworkModel.build({"command": spec}, robots, 0.01, seed=3).link(
        "command", np.arange(robots)
    )
    lost = np.array([link.decide(k).lost for k in range(ticks)])
    return float(lost.mean()), lost


def test_bernoulli_loss_rate_is_the_configured_rate() -> None:
    p, n = 0.1, 20_000 * 8
    rate, lost = _loss_fraction("loss=10%", 20_000, 8)
    assert abs(rate - p) < 4.5 * math.sqrt(p * (1 - p) / n)
    # Independent: a loss does not make the next one likelier.
    after_loss = lost[1:][lost[:-1]].mean()
    assert abs(after_loss - p) < 4.5 * math.sqrt(p * (1 - p) / lost[:-1].sum())


@pytest.mark.parametrize(
    ("spec", "ge"),
    [
        ("loss=ge:0.05/0.5", GilbertElliott(0.05, 0.5)),
        ("loss=ge:0.1/0.2/1%/50%", GilbertElliott(0.1, 0.2, 0.01, 0.5)),
    ],
)
def test_gilbert_elliott_loss_rate_is_the_stationary_rate(spec: str, ge: GilbertElliott) -> None:
    ticks, robots = 20_000, 8
    rate, lost = _loss_fraction(spec, ticks, robots)
    # The chain's correlation (lambda = 1 - p_gb - p_bg) inflates the variance of the mean by
    # at most (1 + lambda) / (1 - lambda); the chain starts good, so add its transient too.
    lam = 1.0 - ge.p_gb - ge.p_bg
    sigma = math.sqrt(ge.rate * (1 - ge.rate) * (1 + abs(lam)) / (1 - abs(lam)) / lost.size)
    transient = ge.bad_fraction / (1 - abs(lam)) / ticks
    assert abs(rate - ge.rate) < 4.5 * sigma + transient, (rate, ge.rate)
    if ge.loss_bad == 1.0 and ge.loss_good == 0.0:
        # Losses come in bursts of mean length 1 / p_bg (geometric).
        runs = [len(r) for col in lost.T for r in "".join("x" if x else "." for x in col).split(".")
                if r]  # fmt: skip
        assert abs(np.mean(runs) - 1 / ge.p_bg) < 0.1 / ge.p_bg


# -- the delay line ----------------------------------------------------------------------------


def test_the_held_tick_is_the_newest_arrived_and_never_goes_back() -> None:
    """Against a brute force: held(k) = max{s <= k : not lost(s), s + delay(s) <= k}."""
    spec = {"state": "3ticks+-3ticks:exp,loss=ge:0.2/0.4/10%/90%"}
    model = NetworkModel.build(spec, 5, 0.01, seed=11)
    decisions = model.link("state", np.arange(5))
    line = model.delay_line("state", np.arange(5))
    sent = []
    previous = np.full(5, NO_MESSAGE)
    for k in range(400):
        d = decisions.decide(k)
        sent.append((k + d.delay_ticks, ~d.lost))
        held = line.step(k).copy()
        for r in range(5):
            arrived = [s for s, (at, ok) in enumerate(sent) if ok[r] and at[r] <= k]
            assert held[r] == max(arrived, default=NO_MESSAGE)
        assert np.all(held >= previous)  # hold the last value: never an older one
        previous = held
    # The spec really reorders and drops (otherwise the brute force proves little).
    arrivals = np.array([at for at, _ in sent])
    assert (arrivals[:-1] > arrivals[1:]).sum() > 50
    assert sum(int((~ok).sum()) for _, ok in sent) > 100


def test_an_inbox_holds_the_last_value_and_the_initial_one_before_any() -> None:
    model = NetworkModel.build({"rk": "2ticks,loss=50%"}, 1, 0.01, seed=4)
    inbox = model.inbox("rk", 0, initial="r0")
    link = model.link("rk", [0])
    got = []
    for k in range(200):
        lost = bool(link.decide(k).lost[0])
        held, value = inbox.receive(k, f"rk{k}")
        got.append((held, value, lost))
        if held == NO_MESSAGE:
            assert value == "r0"
        else:
            assert value == f"rk{held}" and not got[held][2] and held <= k - 2
    assert got[0][:2] == (NO_MESSAGE, "r0") and got[1][:2] == (NO_MESSAGE, "r0")
    # Losses leave the previous value in place for more than one tick somewhere.
    assert any(a[0] == b[0] != NO_MESSAGE for a, b in itertools.pairwise(got))
    assert len(inbox._store) < 10  # delivered-or-dead payloads are dropped
    first = model.inbox("state", 0, initial=FIRST_MESSAGE)
    assert first.receive(0, "tick0") == (0, "tick0")


# -- the reference under the model ------------------------------------------------------------


def _records(scenario: Scenario, ticks: int) -> list[TickRecord]:
    return list(simulate(scenario, n_ticks=ticks))


def _old_reference(scenario: Scenario, ticks: int) -> list[TickRecord]:
    """The reference loop as it was before the channel model, verbatim."""
    world, out = WorldModel(scenario), []
    for _ in range(ticks):
        record = close_loop(world.observe(), scenario)
        out.append(record)
        world.advance(record.u)
    return out


def test_no_network_is_the_old_reference_bit_for_bit() -> None:
    scenario = scenario_with()
    assert not network_model(scenario).active
    records = _records(scenario, 100)
    assert all(r.held is None for r in records)  # the fast path
    assert same_records(records, _old_reference(scenario, 100))
    # A network that never delays or drops takes the per-link path and changes no bit.
    lossless = scenario_with({c: "loss=0%" for c in CHANNELS} | {"seed": 3})
    assert network_model(lossless).active
    records = _records(lossless, 100)
    assert all(r.held is not None for r in records)
    assert same_records(records, _old_reference(scenario, 100))
    # Compensation by an age of zero is the identity.
    assert same_records(_records(scenario_with({"compensate": True}), 100), records)


def test_a_constant_state_delay_of_d_ticks_shifts_what_the_agents_use_by_d() -> None:
    d = 3
    records = _records(scenario_with({"state": f"{d}ticks"}), 60)
    plain = scenario_with()
    assert any(r.repulsion.count.sum() > 0 for r in records)  # obstacles are in play
    for k, record in enumerate(records):
        source = records[max(k - d, 0)].obs  # tick 0's state until tick d's arrives
        expected = close_loop(source, plain)
        assert record.held.state.tolist() == [k - d if k >= d else NO_MESSAGE] * 6
        assert same_bits(record.u, expected.u), k
        assert same_bits(record.adaptation.r_k, expected.adaptation.r_k), k
        assert same_bits(record.held.applied_u, record.u)  # commands are not delayed
        if k + 1 < len(records):
            p, v = integrate(record.obs.p, record.obs.v, record.u, 1.0, 0.05, "zoh")
            assert same_bits(records[k + 1].obs.p, p) and same_bits(records[k + 1].obs.v, v)
    # And it matters: the run is not the undelayed one.
    assert not same_bits(records[-1].obs.p, _old_reference(plain, 60)[-1].obs.p)


def test_command_and_rk_delays_hold_zero_and_r0_until_the_first_arrival() -> None:
    records = _records(scenario_with({"command": "2ticks", "rk": "1tick"}), 30)
    ctrl = scenario_with().controller
    r0 = adapt(np.zeros(6), np.zeros(6), ctrl)
    rows = np.arange(6)
    for k, record in enumerate(records):
        held_rk = records[k - 1].adaptation if k >= 1 else r0
        obs = record.obs
        u = command_step(rows, obs.p, obs.v, obs.target_p, obs.target_v, record.repulsion,
                         held_rk, ctrl)  # fmt: skip
        assert same_bits(record.u, u), k
        applied = records[k - 2].u if k >= 2 else np.zeros((6, 2))
        assert same_bits(record.held.applied_u, applied), k
    assert records[0].adaptation.r_k < ctrl.r0_alpha  # so holding r_0 is a real difference


def test_lost_commands_leave_the_last_command_applied() -> None:
    records = _records(scenario_with({"command": "loss=40%", "seed": 8}), 80)
    held = np.array([r.held.command for r in records])
    for k, record in enumerate(records):
        for i in range(6):
            source = held[k, i]
            want = np.zeros(2) if source == NO_MESSAGE else records[source].u[i]
            assert same_bits(record.held.applied_u[i], want)
    stale = held < np.arange(80)[:, None]
    assert 0.25 < stale.mean() < 0.55  # about 40% of the commands were lost


def test_runs_are_deterministic_for_a_seed_and_differ_for_another() -> None:
    net = MIXED | {"seed": 21}
    a = _records(scenario_with(net), 80)
    b = _records(scenario_with(net), 80)
    c = _records(scenario_with(net | {"seed": 22}), 80)
    assert same_records(a, b)
    assert not same_records(a, c)
    held = np.array([r.held.state for r in a])
    assert len(np.unique(held[-1])) > 1  # robots really hold different ticks


def test_compensation_predicts_positions_by_the_age_and_changes_the_run() -> None:
    p, v = np.array([[1.0, 2.0]]), np.array([[0.5, -1.0]])
    assert same_bits(predict_positions(p, v, 0.2), np.array([[1.1, 1.8]]))
    delayed = _records(scenario_with({"state": "4ticks"}), 60)
    compensated = _records(scenario_with({"state": "4ticks", "compensate": True}), 60)
    assert not same_records(delayed, compensated)
    # At tick k the compensated agents act on tick k-4's state carried forward by 4 dt.
    ctrl = scenario_with().controller
    k = 40
    src = compensated[k - 4].obs
    age = 4 * 0.05
    view_p = predict_positions(src.p, src.v, age)
    view_o = predict_positions(src.obstacle_p, src.obstacle_v, age)
    rep = repulsion_step(view_p, src.v, view_o, src.obstacle_v, src.sensed, ctrl)
    assert same_bits(compensated[k].repulsion.force, rep.force)


# -- the per-node path -------------------------------------------------------------------------


def _wire(message):
    return decode(message.kind, encode(message))


def per_node_run(scenario: Scenario, ticks: int) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """The nodes' logic, one robot at a time, each receiver with its own Inbox (the wiring
    the distributed nodes follow), messages through msgpack. Returns (p, r_k, u) per tick."""
    model = network_model(scenario)
    ctrl, dt, n = scenario.controller, scenario.sim.dt, scenario.n_robots
    world = WorldModel(scenario)
    state_in = [model.inbox("state", i, FIRST_MESSAGE) for i in range(n)]
    rk_in = [model.inbox("rk", i, adapt(np.zeros(1), np.zeros(1), ctrl)) for i in range(n)]
    repulsion_in = [model.inbox("repulsion", i, (0.0, 0.0)) for i in range(n)]
    command_in = [model.inbox("command", i, np.zeros(2)) for i in range(n)]
    out = []
    for k in range(ticks):
        obs = world.observe()
        header = Header(k, obs.t, "world", 1)
        state_msg = _wire(
            State(header, obs.p, obs.v, obs.target_p, obs.target_v, sensing_robots(obs))
        )
        # Agents, step 1.
        views, repulsions, sums, counts = [], [], np.zeros(n), np.zeros(n)
        for i in range(n):
            sensing_msg = _wire(Sensing(header, i, *sensed_by(obs, i)))
            _, (state, sensing) = state_in[i].receive(k, (state_msg, sensing_msg))
            age = (k - state.header.tick) * dt
            p, sensed_p, target_p = state.p, sensing.p, state.target_p
            if model.compensate:
                p = predict_positions(state.p, state.v, age)
                sensed_p = predict_positions(sensing.p, sensing.v, age)
                target_p = predict_positions(state.target_p, state.target_v, age)
            ones = np.ones((1, sensing.ids.shape[0]))
            rep = repulsion_step(p[i : i + 1], state.v[i : i + 1], sensed_p, sensing.v, ones, ctrl)
            views.append((p, state, target_p))
            repulsions.append(rep)
            # The coordinator, as robot i's repulsion comes in.
            message = (float(rep.magnitude_sum[0]), float(rep.count[0]))
            _, (sums[i], counts[i]) = repulsion_in[i].receive(k, message)
        adaptation = adapt(sums, counts, ctrl)
        # Agents, step 2; then the world.
        u, applied = np.empty((n, 2)), np.empty((n, 2))
        for i in range(n):
            _, held_rk = rk_in[i].receive(k, Adaptation(adaptation.r_k, adaptation.r_alpha,
                                                        adaptation.k_d))  # fmt: skip
            p, state, target_p = views[i]
            row = command_step(np.array([i]), p, state.v, target_p, state.target_v,
                               repulsions[i], held_rk, ctrl)  # fmt: skip
            u[i] = row[0]
            _, applied[i] = command_in[i].receive(k, row[0].copy())
        out.append((obs.p.copy(), adaptation.r_k, u))
        world.advance(applied)
    return out


@pytest.mark.parametrize("compensate", [False, True], ids=["plain", "compensated"])
def test_the_per_node_path_equals_the_reference_bit_for_bit(compensate: bool) -> None:
    scenario = scenario_with(MIXED | {"seed": 5, "compensate": compensate})
    records = _records(scenario, 120)
    nodes = per_node_run(scenario, 120)
    for k, (record, (p, r_k, u)) in enumerate(zip(records, nodes, strict=True)):
        assert same_bits(record.obs.p, p), k
        assert same_bits(record.adaptation.r_k, r_k), k
        assert same_bits(record.u, u), k
    assert any(r.adaptation.r_k < scenario.controller.r0_alpha for r in records)


def test_the_trace_metadata_carries_the_network_and_the_seed(tmp_path: Path) -> None:
    out = tmp_path / "net.mcap"
    flags = ["--latency", "state=50ms+-10ms,loss=2%", "--latency", "rk@1=2ticks", "--seed", "42"]
    assert main(["simulate", "paper-fig5", "--duration", "0.2", "-o", str(out), *flags]) == 0
    with out.open("rb") as f:
        [meta] = [m.metadata for m in make_reader(f).iter_metadata() if m.name == "swarm.run"]
    assert meta["network_seed"] == "42"
    assert json.loads(meta["network"]) == {
        "seed": 42, "compensate": False, "state": "50ms+-10ms,loss=2%", "rk@1": "2ticks",
    }  # fmt: skip
    assert json.loads(meta["config"])["network"]["seed"] == 42
