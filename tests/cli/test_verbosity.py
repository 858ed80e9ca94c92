"""The one ``-q``/``-v`` contract (docs/cli.md, "Output"), command by command: ``-q`` prints
nothing but errors and what was asked for by name, ``-v`` adds what the command's row says,
and each command's help is its row."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarm.cli.args import VERBOSITY
from swarm.cli.main import build_parser
from swarm.config.scenario import builtin_names, builtin_path
from tests.processes import SWARM, Reaper, free_port, router, stop_all

DOC = Path(__file__).parents[2] / "docs" / "cli.md"
TINY = ["paper-fig5", "--duration", "0.3"]


def _swarm(
    *args: str, cwd: Path, env: dict[str, str] | None = None, timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*SWARM, *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def _commands() -> Iterator[tuple[str, argparse.ArgumentParser]]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    yield from sub.choices.items()


@pytest.fixture(scope="module")
def trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("verbosity")
    assert _swarm("simulate", *TINY, "-o", "t.mcap", "-q", cwd=d).returncode == 0
    return d / "t.mcap"


def test_every_commands_help_is_its_row_of_the_written_contract() -> None:
    doc = DOC.read_text()
    names = set()
    for name, parser in _commands():
        names.add(name)
        helps = {a.dest: a.help for a in parser._actions if a.dest in ("quiet", "verbose")}
        quiet, verbose = VERBOSITY[name]
        assert helps == {"quiet": quiet, "verbose": verbose}, name
        assert f"| `{name}` | {quiet} | {verbose} |" in doc, name
    assert names == set(VERBOSITY)


def test_no_help_names_a_flag_its_command_lacks() -> None:
    for name, parser in _commands():
        flags = {option for a in parser._actions for option in a.option_strings}
        for action in parser._actions:
            for word in (action.help or "").replace(",", " ").replace(")", " ").split():
                if word.startswith("--") and len(word) > 2:
                    assert word.rstrip(".;:") in flags, (name, action.dest, word)


def test_scenarios(tmp_path: Path) -> None:
    quiet = _swarm("scenarios", "-q", cwd=tmp_path)
    assert quiet.stdout.split() == builtin_names() and quiet.stderr == ""
    default = _swarm("scenarios", cwd=tmp_path).stdout
    verbose = _swarm("scenarios", "-v", cwd=tmp_path).stdout
    assert builtin_path("paper-fig5") in verbose and builtin_path("paper-fig5") not in default
    assert set(default.splitlines()) < set(verbose.splitlines())
    assert _swarm("scenarios", "-q", "--show", "paper-fig5", cwd=tmp_path).stdout.startswith("#")


def test_simulate(tmp_path: Path) -> None:
    quiet = _swarm("simulate", *TINY, "-o", "q.mcap", "-q", cwd=tmp_path)
    assert (quiet.returncode, quiet.stdout, quiet.stderr) == (0, "", "")
    default = _swarm("simulate", *TINY, "-o", "d.mcap", cwd=tmp_path)
    verbose = _swarm("simulate", *TINY, "-o", "v.mcap", "-v", cwd=tmp_path)
    assert "formation rmse" in default.stdout and default.stderr == ""
    assert "messages" not in default.stdout
    assert verbose.stderr.startswith("swarm simulate: paper-fig5 (paper-fig5): 4 robots, ")
    assert "30 ticks of dt = 0.01 s" in verbose.stderr
    assert "    /world/state" in verbose.stdout and "messages" in verbose.stdout


def test_analyze(trace: Path, tmp_path: Path) -> None:
    quiet = _swarm("analyze", str(trace), "-q", cwd=tmp_path)
    assert (quiet.returncode, quiet.stdout, quiet.stderr) == (0, "", "")
    document = _swarm("analyze", str(trace), "-q", "--json", cwd=tmp_path)
    assert json.loads(document.stdout)["ticks"] == 30 and document.stderr == ""
    verbose = _swarm("analyze", str(trace), "-v", cwd=tmp_path)
    assert "formation rmse" in verbose.stdout
    assert (
        "/world/state" in verbose.stdout
        and "/world/state" not in _swarm("analyze", str(trace), cwd=tmp_path).stdout
    )
    both = _swarm("analyze", str(trace), "-v", "--json", cwd=tmp_path)
    assert json.loads(both.stdout)["ticks"] == 30 and "/world/state" in both.stderr


def test_convert(trace: Path, tmp_path: Path) -> None:
    quiet = _swarm("convert", str(trace), "-o", "q.mcap", "-q", cwd=tmp_path)
    assert (quiet.returncode, quiet.stdout, quiet.stderr) == (0, "", "")
    default = _swarm("convert", str(trace), "-o", "d.mcap", cwd=tmp_path).stdout
    verbose = _swarm("convert", str(trace), "-o", "v.mcap", "-v", cwd=tmp_path).stdout
    assert len(default.splitlines()) == 1 and "swarm.wire.State" in verbose


def test_compare(trace: Path, tmp_path: Path) -> None:
    other = tmp_path / "o.mcap"
    changed = ["--set", "controller.k_ip_t=1.7", "-o", str(other), "-q"]
    assert _swarm("simulate", *TINY, *changed, cwd=tmp_path).returncode == 0
    same = _swarm("compare", str(trace), str(trace), "-q", cwd=tmp_path)
    different = _swarm("compare", str(trace), str(other), "-q", cwd=tmp_path)
    assert (same.returncode, same.stdout, same.stderr) == (0, "", "")
    assert (different.returncode, different.stdout, different.stderr) == (1, "", "")
    verbose = _swarm("compare", str(trace), str(other), "-v", cwd=tmp_path).stdout
    assert "runs are different" in verbose
    assert f"{other}: scenario paper-fig5, run " in verbose and "swarm simulate" in verbose


def test_sweep(tmp_path: Path) -> None:
    grid = ["sweep", *TINY, "--latency", "state=0,2ticks", "--jobs", "1", "--window", "0.1"]
    quiet = _swarm(*grid, "-q", cwd=tmp_path)
    assert (quiet.returncode, quiet.stdout, quiet.stderr) == (0, "", "")
    verbose = _swarm(*grid, "-v", cwd=tmp_path).stdout
    assert "rerun a point alone:" in verbose
    rerun = next(line for line in verbose.splitlines() if line.strip().startswith("1: "))
    command = rerun.split(": ", 1)[1].split()
    assert command[:3] == ["swarm", "simulate", "paper-fig5"]
    assert "--latency=state=2ticks" in command and "--duration=0.3" in command
    # the command reruns the point: it is a valid simulate
    again = _swarm(*command[1:], "-o", "p.mcap", "-q", cwd=tmp_path)
    assert again.returncode == 0, again.stderr


def test_theory(tmp_path: Path) -> None:
    run = ["theory", "paper-fig5", "--duration", "4", "--window", "1", "--channel", "state"]
    quiet = _swarm(*run, "-q", cwd=tmp_path)
    assert (quiet.returncode, quiet.stdout, quiet.stderr) == (0, "", "")
    default = _swarm(*run, cwd=tmp_path)
    verbose = _swarm(*run, "-v", "--json", cwd=tmp_path)
    assert "state" in default.stdout and "swarm theory:" not in default.stderr
    assert verbose.stderr.startswith("swarm theory: paper-fig5 (paper-fig5): 4 robots, ")
    assert "400 ticks of dt = 0.01 s" in verbose.stderr
    assert json.loads(verbose.stdout)["robots"] == 4  # -v leaves stdout the document


def test_certs(tmp_path: Path) -> None:
    quiet = _swarm("certs", "q", "--robots", "2", "-q", cwd=tmp_path)
    assert (quiet.returncode, quiet.stdout, quiet.stderr) == (0, "", "")
    assert (tmp_path / "q" / "agent-1.pem").is_file()
    default = _swarm("certs", "d", "--robots", "2", cwd=tmp_path).stderr
    verbose = _swarm("certs", "v", "--robots", "2", "-v", cwd=tmp_path).stderr
    assert len(default.splitlines()) == 1
    assert "v/agent-1.pem  v/agent-1-key.pem" in verbose and "v/ca.pem" in verbose


def test_healthcheck_of_nothing(tmp_path: Path) -> None:
    where = ["healthcheck", "router", "--connect", f"tcp/127.0.0.1:{free_port()}"]
    quiet = _swarm(*where, "--timeout", "0.5", "-q", cwd=tmp_path)
    assert (quiet.returncode, quiet.stdout, quiet.stderr) == (1, "", "")
    default = _swarm(*where, "--timeout", "0.5", cwd=tmp_path)
    verbose = _swarm(*where, "--timeout", "0.5", "-v", cwd=tmp_path)
    assert default.returncode == 1 and "healthcheck router:" in default.stderr
    assert "looked at tcp/127.0.0.1:" in verbose.stdout and "of at most 0.5 s" in verbose.stdout


def test_completion_prints_its_code_at_every_level(tmp_path: Path) -> None:
    codes = {_swarm("completion", *flag, cwd=tmp_path).stdout for flag in ([], ["-q"], ["-v"])}
    assert len(codes) == 1 and "complete" in codes.pop()


def _wait_for(member: str, env: dict[str, str], cwd: Path) -> None:
    """Until ``member``'s liveliness token is up (each check waits up to 2 s for it)."""
    for _ in range(30):
        if _swarm("healthcheck", member, "--timeout", "2", "-q", cwd=cwd, env=env).returncode == 0:
            return
    raise AssertionError(f"{member} never came up")


@pytest.mark.timeout(300)
def test_nodes_and_fuzz_by_hand_quiet_and_verbose(tmp_path: Path, reaper: Reaper) -> None:
    """A run of nodes started by hand, each with -q: none prints a line; fuzz with -q and
    -v against it while the world waits for its members."""
    port = free_port()
    env = {**os.environ, "SWARM_CONNECT": f"tcp/127.0.0.1:{port}", "SWARM_RUN": f"q{port}"}
    hub = router(port)
    try:
        pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "cwd": tmp_path, "env": env}
        nodes = {"world": reaper.start([*SWARM, "world", *TINY, "--robots", "2", "-q"], **pipes)}
        _wait_for("world", env, tmp_path)
        fuzz_quiet = _swarm("fuzz", "--count", "20", "-q", cwd=tmp_path, env=env)
        fuzz_verbose = _swarm("fuzz", "--count", "20", "-v", cwd=tmp_path, env=env)
        for name in ("coordinator", "agent", "agent"):
            nodes[f"{name}{len(nodes)}"] = reaper.start([*SWARM, name, "-q"], **pipes)
        nodes["record"] = reaper.start([*SWARM, "record", "-o", "r.mcap", "-q"], **pipes)
        outputs = {name: proc.communicate(timeout=120) for name, proc in nodes.items()}
    finally:
        stop_all([hub])
    assert (fuzz_quiet.returncode, fuzz_quiet.stdout, fuzz_quiet.stderr) == (0, "", "")
    assert json.loads(fuzz_verbose.stdout)["total"] == 20
    assert (
        sum(
            int(line.split()[2])
            for line in fuzz_verbose.stderr.splitlines()
            if line.startswith("swarm fuzz:") and " on " in line
        )
        == 20
    )
    for name, proc in nodes.items():
        assert proc.returncode == 0, (name, outputs[name])
        assert outputs[name] == ("", ""), name
    assert (tmp_path / "r.mcap").is_file()


@pytest.mark.timeout(200)
def test_run_verbose_passes_v_to_every_node(tmp_path: Path) -> None:
    done = _swarm("run", *TINY, "-v", "-o", "v.mcap", cwd=tmp_path, timeout=180)
    assert done.returncode == 0, done.stderr
    for node in ("world", "coordinator", "recorder", "agent#0"):
        assert f"[{node}] session: run " in done.stderr, node
        assert any(line.startswith(f"[{node}] sent ") for line in done.stderr.splitlines())
    assert "[router] router connects to no other router" in done.stderr
    assert "swarm run: world: " in done.stderr and " -v" in done.stderr


@pytest.mark.timeout(200)
def test_run_quiet_interrupted_prints_nothing(tmp_path: Path, reaper: Reaper) -> None:
    trace = tmp_path / "i.mcap"
    proc = reaper.start(
        [*SWARM, "run", "paper-fig5", "-q", "-o", str(trace)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    # under way: the recorder has flushed ticks (it does at least every second)
    for _ in range(600):
        if trace.exists() and trace.stat().st_size > 100_000:
            break
        time.sleep(0.1)
    else:
        pytest.fail("the run never got under way")
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert (proc.returncode, out, err) == (130, "", "")
    assert _swarm("analyze", str(trace), "-q", cwd=tmp_path).returncode == 0
