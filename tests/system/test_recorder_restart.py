"""The recorder killed during a run, with real processes: the run goes on, `swarm run` starts
a recorder again, and `swarm analyze` joins its two files into one run with the gap named."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import pytest

from tests.processes import (
    LINE_TIMEOUT_S,
    SWARM,
    Reaper,
    free_port,
    gone,
    node_env,
    node_pids,
    router,
    start,
    stop_all,
)

pytestmark = pytest.mark.timeout(300)


def analyze_json(*traces: Path) -> tuple[dict, str]:
    done = subprocess.run([*SWARM, "analyze", *map(str, traces), "--json"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout), done.stderr


MODES = {
    "lockstep": ["--duration", "30"],
    # realtime: the joining recorder has no order checks, and nothing it can count at the end.
    # 60 s on the wall clock: the restarted recorder must start and write ticks before the end
    # (a 10 s run left it too little under CI's load: its part held no whole tick)
    "realtime": ["--duration", "60", "--mode", "realtime", "--speed", "1"],
}


@pytest.mark.parametrize("mode", sorted(MODES))
def test_kill_9_of_the_recorder_restarts_it_and_the_two_files_join(
    tmp_path: Path, reaper: Reaper, mode: str
) -> None:
    trace = tmp_path / "run.mcap"
    launcher = reaper.start(
        [*SWARM, "run", "paper-fig5", *MODES[mode], "-o", str(trace), "--no-analysis"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    lines: list[str] = []
    for line in launcher.stderr:  # type: ignore[union-attr]
        lines.append(line)
        if line.startswith("progress:"):  # 2 s into the run: the recorder has flushed
            break
    pids = node_pids("".join(lines))
    os.kill(pids["recorder"], signal.SIGKILL)
    _, rest = launcher.communicate(timeout=240)
    output = "".join(lines) + rest
    assert launcher.returncode == 0, output  # the run is whole; its trace has a gap
    assert "the recorder exited with status -9" in output and "part 2" in output, output
    assert "warning: the trace has a gap: the recorder left at tick" in output, output
    assert all(gone(pid) for pid in pids.values()), output
    part2 = tmp_path / "run.part2.mcap"
    assert trace.is_file() and part2.is_file()

    first, said = analyze_json(trace)
    assert first["truncated"] is True and first["ticks"] > 0
    assert "truncated" in said

    later, said = analyze_json(part2)
    (alone,) = later["parts"]
    assert alone["part"] == 2 and alone["joined_at"] > 0 and alone["truncated"] is False
    assert "part 2 of run" in said

    joined, _ = analyze_json(trace, part2)
    one, two = joined["parts"]
    (gap,) = joined["gaps"]
    assert (one["path"], two["path"]) == (str(trace), str(part2))
    # realtime: the first ticks may be kept out as incomplete (no command had arrived yet)
    assert one["first_tick"] == 0 or (mode == "realtime" and one["first_tick"] < 50), one
    assert one["truncated"] is True and two["truncated"] is False
    assert gap == {"first_tick": one["last_tick"] + 1, "last_tick": two["first_tick"] - 1,
                   "ticks": two["first_tick"] - one["last_tick"] - 1}  # fmt: skip
    assert gap["ticks"] > 0
    assert joined["ticks"] == one["ticks"] + two["ticks"] == first["ticks"] + later["ticks"]
    # the second part ends where the whole run does, and each part holds all its ticks
    # (but those kept out as incomplete: in realtime, ticks before the first commands or
    # under load, at a part's edge or in the gap's)
    span, held = two["last_tick"] + 1, joined["ticks"] + gap["ticks"]
    assert held <= span <= held + joined["incomplete_ticks"], (span, held, joined)
    assert span == held or mode == "realtime", (span, held)
    assert joined["duration_s"] >= later["duration_s"]
    # the world names the loss and the return to the new recorder: its part holds both
    events = [(f["node"], f["kind"], f["tick"]) for f in joined["faults"]]
    assert [(node, kind) for node, kind, _ in events] == [
        ("recorder", "lost"),
        ("recorder", "rejoined"),
    ], events
    # lost at or after the first file's last tick (it was flushed before the kill), back at
    # or after that (the same tick when a loaded world hears of both before it ticks again:
    # in realtime its ticks follow the wall clock, not these events); back no later than the
    # new recorder's first tick (it subscribed before its token came)
    assert one["last_tick"] <= events[0][2] <= events[1][2], events
    assert two["first_tick"] <= events[1][2] + 1, events


def test_the_parts_of_two_runs_are_not_joined(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for path, run in ((a, "run-a"), (b, "run-b")):
        subprocess.run([*SWARM, "simulate", "paper-fig5", "--duration", "1", "-o", str(path),
                        "--run-id", run], check=True, capture_output=True, timeout=120)  # fmt: skip
    done = subprocess.run([*SWARM, "analyze", str(a), str(b)], capture_output=True, text=True,
                          timeout=60)  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "not parts of one run" in done.stderr


def test_a_recorder_started_by_hand_during_a_run_writes_a_later_part(tmp_path: Path) -> None:
    port = free_port()
    env = node_env(port, f"hand{port}")
    one, two = tmp_path / "run.mcap", tmp_path / "later.mcap"
    procs = [router(port)]
    try:
        world = start(["world", "paper-fig5", "--duration", "40", "--progress-lines"], env)
        procs += [world, start(["coordinator"], env), *(start(["agent"], env) for _ in range(4))]
        first = start(["record", "-o", str(one)], env)
        procs.append(first)
        for line in world.stdout:  # type: ignore[union-attr]
            if line.startswith("@progress") and int(line.split()[1]) >= 800:
                break  # two seconds in: the first recorder has flushed
        first.kill()
        second = start(["record", "-o", str(two)], env)  # no --part: it says part 2
        procs.append(second)
        world_out, _ = world.communicate(timeout=LINE_TIMEOUT_S)
        recorder_out, _ = second.communicate(timeout=60)
    finally:
        stop_all(procs)
    assert world.returncode == 0, world_out
    assert "warning: the trace has a gap: the recorder left at tick" in world_out, world_out
    assert second.returncode == 0 and "(part 2 of the run, from tick" in recorder_out, recorder_out
    joined, _ = analyze_json(one, two)
    assert [p["part"] for p in joined["parts"]] == [1, 2] and len(joined["gaps"]) == 1
    assert joined["parts"][1]["last_tick"] == 3999
