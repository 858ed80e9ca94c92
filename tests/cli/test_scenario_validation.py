"""Bad scenarios through the CLI: exit status 2 and one line naming file, field and reason.

Every case goes through ``swarm.cli.main`` in this process (argv in, exit status and stderr
out), and one case of each kind also through the real ``python -m swarm.cli`` as concurrent
processes: a process start costs ~0.4 s, which for every case would be most of the suite.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from swarm.cli import main

# A small valid scenario: two robots 15 m apart, the target far away, no obstacles.
MINIMAL_SCENARIO = """\
[robots]
positions = [[0.0, 0.0], [15.0, 0.0]]

[target]
position = [100.0, 0.0]
"""


@dataclass(frozen=True)
class Case:
    id: str
    toml: str | None  # None: the scenario argument is used as given
    args: tuple[str, ...]
    expect: tuple[str, ...]  # substrings of the one error line, besides "swarm: error:"
    scenario: str = ""  # the scenario argument when toml is None


def _with(extra: str, before: str = "") -> str:
    return before + MINIMAL_SCENARIO + extra


F = "{file}"  # replaced by the scenario's path
CASES = [
    Case("unknown-top-level", _with("", before="bogus = 1\n"), (), (F, "bogus", "unknown key")),
    Case("misspelt-section", _with("[controler]\nc = 1.0\n"), (),
         (F, "controler: unknown key; did you mean controller? (valid keys: meta, sim,",)),
    Case("robots-as-array-of-tables", MINIMAL_SCENARIO.replace("[robots]", "[[robots]]"), (),
         (F, "robots: a table, not an array of tables: write [robots] once, not [[robots]]",)),
    Case("obstacles-as-one-table", _with("[obstacles]\nposition = [50.0, 50.0]\n"), (),
         (F, "obstacles: an array of tables: write [[obstacles]] once per entry, not "
          "[obstacles]",)),
    Case("unknown-section", _with("[extra]\nx = 1\n"), (), (F, "extra", "unknown key")),
    Case("unknown-nested", _with("[controller]\nbogus = 1\n"), (),
         (F, "controller.bogus", "unknown key")),
    Case("unknown-in-list", _with("[[obstacles]]\nposition = [50.0, 50.0]\nradius = 2\n"), (),
         (F, "obstacles.0.radius: unknown key (valid keys: position, velocity, waypoints)",)),
    Case("string-for-number", _with('[controller]\nr1_alpha = "ten"\n'), (),
         (F, "controller.r1_alpha", "valid number")),
    Case("numeric-string", _with('[controller]\nr1_alpha = "12"\n'), (),
         (F, "controller.r1_alpha", "valid number")),
    Case("bool-for-number", _with("[controller]\nk_ip_o = true\n"), (),
         (F, "controller.k_ip_o", "valid number")),
    Case("string-for-list", 'robots.positions = "here"\n[target]\nposition = [1.0, 2.0]\n', (),
         (F, "robots.positions", "valid list")),
    Case("three-coordinates", MINIMAL_SCENARIO.replace("[100.0, 0.0]", "[100.0, 0.0, 1.0]"), (),
         (F, "target.position", "at most 2 items")),
    Case("unknown-integrator", _with('[sim]\nintegrator = "rk4"\n'), (),
         (F, "sim.integrator", "'zoh'")),
    Case("unknown-target-gain", _with('[controller]\ntarget_gain = "printed"\n'), (),
         (F, "controller.target_gain", "'literal'")),
    Case("negative-range", _with("[controller]\nr_beta = -1.0\n"), (),
         (F, "controller.r_beta", "greater than 0")),
    Case("negative-gain", _with("[controller]\nk_iv_j = -0.5\n"), (),
         (F, "controller.k_iv_j", "greater than or equal to 0")),
    Case("negative-collision-radius", _with("[world]\ncollision_radius = -1.0\n"), (),
         (F, "world.collision_radius", "greater than or equal to 0")),
    Case("r1-equals-r0", _with("[controller]\nr1_alpha = 20.0\n"), (),
         (F, "controller", "r1_alpha (20.0) must be smaller than r0_alpha (20.0)")),
    Case("r1-above-r0", _with("[controller]\nr1_alpha = 25.0\nr0_alpha = 15.0\n"), (),
         (F, "controller", "r1_alpha (25.0) must be smaller than r0_alpha (15.0)")),
    Case("one-robot", "[robots]\npositions = [[0.0, 0.0]]\n[target]\nposition = [1.0, 2.0]\n", (),
         (F, "robots", "need at least 2 robots, got 1")),
    Case("no-robots", "[robots]\npositions = []\n[target]\nposition = [1.0, 2.0]\n", (),
         (F, "robots", "need at least 2 robots, got 0")),
    Case("missing-robots", "[target]\nposition = [1.0, 2.0]\n", (), (F, "robots", "required")),
    Case("missing-target", "[robots]\npositions = [[0.0, 0.0], [15.0, 0.0]]\n", (),
         (F, "target", "required")),
    Case("velocities-mismatch", _with("", before="").replace(
        "[[0.0, 0.0], [15.0, 0.0]]", "[[0.0, 0.0], [15.0, 0.0]]\nvelocities = [[1.0, 0.0]]"), (),
         (F, "robots", "1 velocities for 2 positions")),
    Case("robot-on-obstacle", _with("[[obstacles]]\nposition = [0.5, 0.0]\n"), (),
         (F, "robot 0", "obstacle 0", "collision radius")),
    Case("robot-on-waypoint-obstacle",
         _with("[[obstacles]]\nwaypoints = [[0.0, 15.0, 0.8], [10.0, 50.0, 50.0]]\n"), (),
         (F, "robot 1", "obstacle 0", "collision radius")),
    Case("robots-on-each-other", MINIMAL_SCENARIO.replace("[15.0, 0.0]", "[0.5, 0.5]"), (),
         (F, "robots 0 and 1", "collision radius")),
    Case("zero-dt", _with("[sim]\ndt = 0.0\n"), (), (F, "sim.dt", "greater than 0")),
    Case("negative-dt", _with("[sim]\ndt = -0.01\n"), (), (F, "sim.dt", "greater than 0")),
    Case("infinite-duration", _with("[sim]\nduration = inf\n"), (), (F, "sim.duration", "finite")),
    Case("nan-position", MINIMAL_SCENARIO.replace("[15.0, 0.0]", "[nan, 0.0]"), (),
         (F, "robots.positions.1.0", "finite")),
    Case("waypoints-backwards",
         _with("[[obstacles]]\nwaypoints = [[10.0, 50.0, 50.0], [5.0, 60.0, 60.0]]\n"), (),
         (F, "obstacles.0", "strictly increasing")),
    Case("toml-syntax", _with("[sim\ndt = 0.1\n"), (), (F, "toml", "line")),
    Case("toml-duplicate-key", _with("[sim]\ndt = 0.1\ndt = 0.2\n"), (), (F, "toml", "line")),
    Case("missing-file", None, (), ("does-not-exist.toml", "file", "No such file"),
         scenario="does-not-exist.toml"),
    Case("unknown-builtin", None, (), ("paper-fig99", "no such file or built-in", "paper-fig5"),
         scenario="paper-fig99"),
    Case("set-unknown-key", MINIMAL_SCENARIO, ("--set", "controller.bogus=1"),
         ("--set: controller.bogus=1: unknown key (valid keys: r1_alpha, r0_alpha,",)),
    Case("set-misspelt-key", MINIMAL_SCENARIO, ("--set", "controller.r_bta=40"),
         ("--set: controller.r_bta=40: unknown key; did you mean r_beta?",)),
    Case("set-inside-a-value", MINIMAL_SCENARIO, ("--set", "target.position=[1.0, nan]"),
         ("--set: target.position=[1.0, nan]: target.position.1: ", "finite")),
    Case("set-no-equals", MINIMAL_SCENARIO, ("--set", "controller.c"),
         ("--set", "controller.c", "expected SECTION.KEY=VALUE")),
    Case("set-no-section", MINIMAL_SCENARIO, ("--set", "c=1"), ("--set", "c", "SECTION.KEY")),
    Case("set-empty-part", MINIMAL_SCENARIO, ("--set", "controller..c=1"),
         ("--set", "controller..c", "SECTION.KEY")),
    Case("set-bare-word-for-number", MINIMAL_SCENARIO, ("--set", "controller.c=lots"),
         ("--set: controller.c=lots: ", "valid number")),
    Case("set-no-such-entry", MINIMAL_SCENARIO, ("--set", "robots.positions.5.0=1"),
         ("--set", "robots.positions.5", "no such entry")),
    Case("set-into-a-list", MINIMAL_SCENARIO, ("--set", "target.position.x=1"),
         ("--set", "target.position.x", "list")),
    Case("robots-1", MINIMAL_SCENARIO, ("--robots", "1"),
         ("--robots", "need at least 2 robots, got 1")),
    Case("robots-0", MINIMAL_SCENARIO, ("--robots", "0"),
         ("--robots", "need at least 2 robots, got 0")),
    Case("robots-on-malformed-obstacle", _with("[[obstacles]]\nposition = [1.0]\n"),
         ("--robots", "5"), (F, "obstacles.0.position")),
    Case("robots-on-malformed-controller", _with("", before="controller = 5\n"),
         ("--robots", "5"), (F, "controller", "valid dictionary")),
    Case("zero-duration-flag", MINIMAL_SCENARIO, ("--duration", "0"),
         ("--duration: 0: ", "greater than 0")),
]  # fmt: skip


# One of each kind of failure, run as real processes.
SUBPROCESS = (
    "unknown-nested", "bool-for-number", "robot-on-obstacle", "toml-syntax", "missing-file",
    "set-no-equals", "robots-1", "robots-as-array-of-tables", "set-misspelt-key",
)  # fmt: skip
BY_ID = {case.id: case for case in CASES}


def _argv(case: Case, root: Path) -> tuple[str, list[str]]:
    if case.toml is None:
        scenario = case.scenario
    else:
        path = root / f"{case.id}.toml"
        path.write_text(case.toml, encoding="utf-8")
        scenario = str(path)
    out = str(root / f"{case.id}.mcap")
    return scenario, ["simulate", scenario, *case.args, "--no-progress", "-o", out]


def _check(case: Case, scenario: str, status: int, stdout: str, stderr: str, root: Path) -> None:
    assert "Traceback" not in stderr, stderr
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr
    line = lines[0]
    assert line.startswith("swarm: error: "), line
    for part in case.expect:
        assert part.replace(F, scenario) in line, (part, line)
    assert status == 2, (status, line)
    assert stdout == ""
    assert not (root / f"{case.id}.mcap").exists()  # nothing was run or written


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_scenario_is_one_line_and_exit_2(
    case: Case, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)  # a relative missing file is looked up here
    scenario, argv = _argv(case, tmp_path)
    status = main(argv)
    captured = capsys.readouterr()
    _check(case, scenario, status, captured.out, captured.err, tmp_path)


def test_an_error_in_a_flag_names_the_flag_not_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario, argv = _argv(BY_ID["set-misspelt-key"], tmp_path)
    assert main(argv) == 2
    line = capsys.readouterr().err
    assert scenario not in line and line.startswith("swarm: error: --set: controller.r_bta=40")


def test_error_names_the_file_first(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # "swarm: error: FILE: FIELD: REASON" for everything found inside a file.
    scenario, argv = _argv(BY_ID["unknown-nested"], tmp_path)
    assert main(argv) == 2
    assert capsys.readouterr().err == (
        f"swarm: error: {scenario}: controller.bogus: unknown key (valid keys: r1_alpha, "
        "r0_alpha, k_iv_j, k_ip_1j, k_ip_2j, r_beta, k_ip_o, k_ip_delta, r_tau, k_ip_t, k_iv_t, "
        "k_iv_o, c, target_gain)\n"
    )


def test_through_the_real_cli(tmp_path: Path) -> None:
    """The same cases as separate interpreters: status, stderr and no traceback for real."""
    running = []
    for case_id in SUBPROCESS:
        case = BY_ID[case_id]
        scenario, argv = _argv(case, tmp_path)
        proc = subprocess.Popen(
            [sys.executable, "-m", "swarm.cli", *argv],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        running.append((case, scenario, proc))
    try:
        for case, scenario, proc in running:
            stdout, stderr = proc.communicate(timeout=120)
            _check(case, scenario, proc.returncode, stdout, stderr, tmp_path)
    finally:
        for _, _, proc in running:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
