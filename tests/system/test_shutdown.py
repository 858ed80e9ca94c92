"""A quiet, meaningful shutdown: no launcher-only lines by hand, exit 0 when asked to stop."""

from __future__ import annotations

import signal

import pytest

from tests.processes import InterruptedRun, Reaper, free_port, node_env, router, start, stop_all


@pytest.mark.timeout(180)
def test_hand_run_nodes_print_no_progress_lines_and_stop_with_0_on_sigint() -> None:
    port = free_port()
    env = node_env(port, f"quiet{port}")
    procs = [router(port)]
    try:
        world = start(["world", "paper-fig5", "--robots", "2", "--duration", "600"], env)
        procs.append(world)
        procs.append(start(["coordinator"], env))
        agents = [start(["agent"], env) for _ in range(2)]
        procs += agents
        recorder = start(["record", "-o", "/dev/null"], env)
        procs.append(recorder)
        lines: list[str] = []
        for line in world.stdout:  # type: ignore[union-attr]
            lines.append(line)
            if "members up" in line:
                break
        world.send_signal(signal.SIGINT)  # Ctrl-C in the world's terminal
        out, _ = world.communicate(timeout=60)
        output = "".join(lines) + out
        assert world.returncode == 0, output
        assert "@progress" not in output  # only for a launcher that asks (--progress-lines)
        assert "rejected" not in output, output
        assert "stopped by SIGINT" in output
        for agent in agents:
            agent_out, _ = agent.communicate(timeout=60)
            assert agent.returncode == 0, agent_out
        rec_out, _ = recorder.communicate(timeout=60)
        assert recorder.returncode == 0, rec_out
        assert "(stopped at tick" in rec_out
    finally:
        stop_all(procs)


@pytest.mark.timeout(180)
def test_ctrl_c_of_swarm_run_ends_every_node_with_0(reaper: Reaper) -> None:
    launcher = InterruptedRun(reaper, ["paper-fig5", "-o", "/dev/null", "--no-analysis"])
    output = launcher.interrupt()
    assert launcher.returncode == 130, output  # the launcher itself was interrupted
    assert "exited with status" not in output and "rejected a" not in output, output
    assert "@progress" not in output
