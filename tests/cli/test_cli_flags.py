"""The command line's vocabulary: every shared flag has one spelling, with help, everywhere."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from swarm.cli.args import VERBOSITY
from swarm.cli.main import build_parser, main, version

Cli = Callable[..., subprocess.CompletedProcess[str]]

# dest -> the one visible spelling it has on every command that takes it
SHARED = {
    "run_id": ("--run-id",),
    "quiet": ("-q", "--quiet"),
    "verbose": ("-v", "--verbose"),
    "plots": ("--plots",),
    "connect": ("--connect",),
    "listen": ("--listen",),
    "lowlatency": ("--lowlatency",),
    "json": ("--json",),
    "scenario": (),
}
HIDDEN_ALIASES = {"--run", "--out"}


def _commands() -> Iterator[tuple[str, argparse.ArgumentParser]]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    yield from sub.choices.items()


def _visible(parser: argparse.ArgumentParser) -> Iterator[argparse.Action]:
    for action in parser._actions:
        if action.help != argparse.SUPPRESS and not isinstance(action, argparse._HelpAction):
            yield action


def test_every_flag_of_every_command_has_help() -> None:
    missing = [
        f"swarm {name} {'/'.join(a.option_strings) or a.dest}"
        for name, parser in _commands()
        for a in _visible(parser)
        if not (a.help or "").strip()
    ]
    assert not missing, missing


def test_shared_flags_have_one_spelling_on_every_command() -> None:
    spellings: dict[str, set[tuple[str, ...]]] = {}
    by_option: dict[str, set[str]] = {}
    for name, parser in _commands():
        dests = set()
        for a in _visible(parser):
            spellings.setdefault(a.dest, set()).add(tuple(a.option_strings))
            dests.add(a.dest)
            for option in a.option_strings:
                by_option.setdefault(option, set()).add(a.help or "")
                assert option not in HIDDEN_ALIASES, (name, option)
        assert {"quiet", "verbose"} <= dests, name
        output = [a for a in _visible(parser) if "--output" in a.option_strings]
        assert all(a.option_strings == ["-o", "--output"] for a in output), name
    for dest, expected in SHARED.items():
        assert spellings[dest] == {expected}, (dest, spellings[dest])
    # -q and -v mean one thing, the written contract (docs/cli.md), whose row for each
    # command is its help: no help names what its command lacks
    assert by_option["--quiet"] == {quiet for quiet, _ in VERBOSITY.values()}
    assert by_option["--verbose"] == {verbose for _, verbose in VERBOSITY.values()}


def test_every_command_runs_with_run_id_and_output_spellings() -> None:
    parser = build_parser()
    for argv in (["agent", "--run-id", "demo"], ["agent", "--run", "demo"]):
        assert parser.parse_args(argv).run_id == "demo"
    for flag in ("-o", "--output", "--out"):
        assert parser.parse_args(["sweep", "paper-fig5", flag, "d"]).out == "d"
    args = parser.parse_args(["run", "paper-fig5", "--lowlatency", "-q"])
    assert args.lowlatency and args.quiet


def test_version(swarm_cli: Cli) -> None:
    result = swarm_cli("--version")
    assert result.returncode == 0
    assert result.stdout.strip() == f"swarm {version()}" and version() != "unknown"


def test_completion_prints_shell_code(swarm_cli: Cli) -> None:
    result = swarm_cli("completion", "bash")
    assert result.returncode == 0 and "complete" in result.stdout and "swarm" in result.stdout


@pytest.mark.timeout(120)
def test_quiet_run_with_lowlatency_prints_nothing(swarm_cli: Cli, tmp_path: object) -> None:
    result = swarm_cli(
        "run", "paper-fig5", "--duration", "0.3", "--lowlatency", "-q", "-o", "q.mcap",
        timeout=100,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert result.stdout == "" and result.stderr == ""


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (
            ["analyze", "t.mcap", "--fsp", "3"],
            "swarm analyze: error: unrecognized arguments: --fsp 3; did you mean --fps?",
        ),
        (
            ["simulate", "paper-fig5", "--sett=controller.c=1"],
            "swarm simulate: error: unrecognized arguments: --sett=controller.c=1; did you mean "
            "--set?",
        ),
        (["analyse", "t.mcap"], "(choose from 'scenarios', 'simulate', 'analyze',"),
        (["analyse", "t.mcap"], "; did you mean analyze?"),
        (
            ["analyze", "t.mcap", "--video-view", "folow"],
            "invalid choice: 'folow' (choose from 'follow', 'whole'); did you mean follow?",
        ),
        (
            ["compare", "a.mcap", "b.mcap", "--zzz"],
            "swarm compare: error: unrecognized arguments: --zzz (see --help)",
        ),
        # PART.mcap is optional: only the file is missing
        (
            ["analyze"],
            "swarm analyze: error: the following arguments are required: FILE.mcap (see --help)",
        ),
    ],
)
def test_a_mistyped_flag_or_command_names_the_nearest_valid_one(
    argv: list[str], line: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert line in err and len(err.splitlines()) == 1


def _complete(line: str, cwd: Path) -> list[str]:
    """What ``swarm completion``'s shell code would offer for ``line`` (argcomplete's
    protocol: the request in the environment, the answer on file descriptor 8)."""
    read, write = os.pipe()
    env = {**os.environ, "_ARGCOMPLETE": "1", "COMP_LINE": line}
    env.update(COMP_POINT=str(len(line)), _ARGCOMPLETE_IFS="\n", COMP_TYPE="9")
    code = f"import os; os.dup2({write}, 8); from swarm.cli.main import main; main()"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    proc = subprocess.Popen(
        [sys.executable, "-c", code], env=env, pass_fds=(write,), cwd=cwd, **quiet
    )
    os.close(write)
    with os.fdopen(read, "rb") as answer:
        out = answer.read().decode()
    proc.wait(timeout=60)
    return out.split("\n")


def test_completion_offers_scenario_names_and_toml_files(tmp_path: Path) -> None:
    (tmp_path / "mine.toml").write_text("")
    (tmp_path / "notes.txt").write_text("")
    (tmp_path / "more").mkdir()
    assert _complete("swarm simulate pap", tmp_path) == ["paper-fig5", "paper-fig7", "paper-fig9"]
    offered = set(_complete("swarm run m", tmp_path))
    assert offered == {"moving-obstacles", "mine.toml", "more/"}  # no notes.txt


def test_completion_offers_channels_after_latency_not_files(tmp_path: Path) -> None:
    (tmp_path / "state.mcap").write_text("")
    assert _complete("swarm simulate paper-fig5 --latency st", tmp_path) == ["state=", "state@"]
    assert "rk@" in _complete("swarm sweep paper-fig5 --latency r", tmp_path)
    assert _complete("swarm run paper-fig5 --latency n", tmp_path) == ["neighbour=", "neighbour@"]
