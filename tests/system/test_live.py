"""The live view: a real Foxglove WebSocket client (the ``websockets`` package speaking the
Foxglove WebSocket protocol: advertise, subscribe, binary MessageData) against a real
``swarm run`` with ``--live``, every process in its own process group, stopped at the end.

The client offers both names of the protocol, as Foxglove's app does: ``foxglove.sdk.v1``,
which foxglove-sdk 0.30's server speaks (it refuses a client offering only the older name),
and ``foxglove.websocket.v1``; the ops and the binary framing are the same."""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import time
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from tests.processes import SWARM, Reaper, free_port

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01  # binary opcode of the protocol
CONNECT_DEADLINE_S = 60.0


def _connect(port: int, proc: subprocess.Popen[str]) -> ClientConnection:
    """The first successful handshake; the server comes up with the recorder."""
    deadline = time.monotonic() + CONNECT_DEADLINE_S
    while True:
        try:
            protocols: list = SUBPROTOCOLS  # the package types them as its Subprotocol
            return connect(f"ws://127.0.0.1:{port}", subprotocols=protocols, open_timeout=5,
                           max_size=None)  # fmt: skip
        except OSError:
            assert proc.poll() is None, "swarm run ended before its live view came up"
            assert time.monotonic() < deadline, "no live view within the deadline"
            time.sleep(0.05)


@pytest.mark.timeout(240)
def test_a_foxglove_client_receives_the_robots_of_a_running_swarm(
    tmp_path: object, reaper: Reaper
) -> None:
    port = free_port()
    proc = reaper.start(
        [
            *SWARM,
            "run",
            "paper-fig5",
            "--duration",
            "20",
            "--live",
            f"127.0.0.1:{port}",
            "--no-progress",
            "--no-analysis",
            "-o",
            str(tmp_path) + "/live.mcap",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
    )
    with _connect(port, proc) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        channels: dict[str, dict[str, object]] = {}
        while "/viz/scene" not in channels:
            message = json.loads(ws.recv(timeout=30))
            if message["op"] == "advertise":
                channels.update({c["topic"]: c for c in message["channels"]})
        scene = channels["/viz/scene"]
        assert scene["schemaName"] == "foxglove.SceneUpdate" and scene["encoding"] == "json"
        assert {"/swarm/summary", "/viz/robots", "/log"} <= set(channels)
        subscribe = {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": scene["id"]}]}
        ws.send(json.dumps(subscribe))
        scenes = 0
        try:
            while scenes < 10:
                frame = ws.recv(timeout=60)
                if isinstance(frame, str):
                    continue  # status, advertise, unadvertise...
                opcode, subscription, _log_time = struct.unpack_from("<BIQ", frame)
                if opcode != MESSAGE_DATA:
                    continue
                assert subscription == 7
                update = json.loads(frame[13:])
                robots = update["entities"][0]
                assert robots["id"] == "robots" and len(robots["spheres"]) == 4
                scenes += 1
        except ConnectionClosed:
            pass
        assert scenes >= 10


@pytest.mark.timeout(240)
def test_a_live_lockstep_run_is_paced_to_speed_and_names_the_layout(tmp_path: object) -> None:
    port = free_port()
    done = subprocess.run(
        [
            *SWARM,
            "run",
            "paper-fig5",
            "--duration",
            "1",
            "--speed",
            "2",
            f"--live=127.0.0.1:{port}",
            "--no-progress",
            "--no-analysis",
            "-o",
            f"{tmp_path}/paced.mcap",
        ],
        capture_output=True,
        text=True,
        timeout=200,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    layout = Path(__file__).parents[2] / "swarm" / "trace" / "foxglove-layout.json"
    assert (
        f"[recorder] live view: ws://127.0.0.1:{port} (Foxglove: Open connection, then Layouts "
        f"> Import from file: {layout}); lockstep paced to 2x the wall clock (--speed)"
    ) in done.stderr
    # 100 ticks of 0.01 s at 2x: the last state goes out 99 * 0.005 s after the first, at
    # the earliest (a loaded machine only makes it later)
    wall = float(re.search(r"\[world\] 100 ticks in ([0-9.]+) s", done.stderr)[1])
    assert wall >= 0.49


def test_an_unpaced_live_view_says_it_runs_as_fast_as_it_can(tmp_path: object) -> None:
    done = subprocess.run(
        [
            *SWARM,
            "simulate",
            "paper-fig5",
            "--duration",
            "0.2",
            "--live=127.0.0.1:0",
            "--no-progress",
            "-o",
            f"{tmp_path}/fast.mcap",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "foxglove-layout.json); lockstep runs as fast as it can: --speed 1 paces it" in (
        done.stderr
    )
