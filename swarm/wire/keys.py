"""Key expressions, built in one place and namespaced by run id (docs/protocol.md).

Every key starts with its publisher's name, ``swarm/<run>/<owner>/...``, so a router ACL can
allow each node to publish only under its own prefix.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "swarm"
_RUN_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def valid_run_id(run_id: str) -> bool:
    # fullmatch: with match, "$" also accepts a trailing newline.
    return bool(_RUN_ID.fullmatch(run_id))


def _robot_index(text: str) -> bool:
    """A robot index exactly as the builders write it: ASCII digits, no leading zero."""
    return text.isascii() and text.isdigit() and text == str(int(text))


@dataclass(frozen=True)
class Keys:
    run: str

    def __post_init__(self) -> None:
        if not valid_run_id(self.run):
            raise ValueError(f"run id {self.run!r} must be 1-64 of [A-Za-z0-9_-]")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run}"

    # world -> everyone
    def state(self) -> str:
        return f"{self.prefix}/world/state"

    # world -> recorder (ground truth; robots only learn what they sense)
    def obstacles(self) -> str:
        return f"{self.prefix}/world/obstacles"

    # world -> agent i
    def sensing(self, robot: int) -> str:
        return f"{self.prefix}/world/sensing/{robot}"

    # agent i -> coordinator
    def repulsion(self, robot: int) -> str:
        return f"{self.prefix}/agent/{robot}/repulsion"

    def repulsions(self) -> str:
        """Every robot's repulsion key (the coordinator's subscription)."""
        return f"{self.prefix}/agent/*/repulsion"

    # coordinator -> agents
    def rk(self) -> str:
        return f"{self.prefix}/coordinator/rk"

    # agent i -> world
    def command(self, robot: int) -> str:
        return f"{self.prefix}/agent/{robot}/command"

    def commands(self) -> str:
        """Every robot's command key (the world's subscription)."""
        return f"{self.prefix}/agent/*/command"

    # recorder-derived visualisation (MCAP only, never published on Zenoh)
    def scene(self) -> str:
        return f"{self.prefix}/viz/scene"

    # receiver -> recorder: the channel model's decisions (realtime; docs/latency.md)
    def net(self, member: str) -> str:
        """``member`` is ``world``, ``coordinator`` or ``agent/<i>``."""
        return f"{self.prefix}/{member}/net"

    # control: the end-of-run handshake (docs/protocol.md)
    def end(self) -> str:
        return f"{self.prefix}/world/end"

    def tally(self, member: str) -> str:
        """``member`` is ``world``, ``coordinator``, ``recorder`` or ``agent/<i>``."""
        return f"{self.prefix}/{member}/tally"

    # observer -> recorder: a node lost, back, or a fault policy acting (docs/reliability.md)
    def fault(self, member: str) -> str:
        """``member`` is the observer: ``world`` or ``agent/<i>``."""
        return f"{self.prefix}/{member}/fault"

    # queryables served by the world
    def config(self) -> str:
        return f"{self.prefix}/world/config"

    def slots(self) -> str:
        return f"{self.prefix}/world/slots"

    # liveliness tokens, one per node
    def alive(self, member: str) -> str:
        return f"{self.prefix}/alive/{member}"

    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"

    def alive_agents(self) -> str:
        """Every agent's token: identical replicas claim their slot at run time."""
        return f"{self.prefix}/alive/agent/*"

    def member_of_alive(self, key: str) -> str | None:
        head = f"{self.prefix}/alive/"
        return key[len(head) :] if key.startswith(head) else None

    def all(self) -> str:
        return f"{self.prefix}/**"

    def owner_of(self, key: str) -> str | None:
        """The only member allowed to publish on ``key`` (the ACL of docs/protocol.md)."""
        rest = key[len(self.prefix) + 1 :].split("/")
        if rest[0] in ("world", "coordinator", "recorder"):
            return rest[0]
        if rest[0] == "agent" and len(rest) > 1:
            return f"agent/{rest[1]}"
        return None

    def robot_of(self, key: str) -> int | None:
        """The robot a per-robot key belongs to (agent/<i>/..., world/sensing/<i>)."""
        match key[len(self.prefix) + 1 :].split("/"):
            case ["agent", robot, *_] if robot.isdigit():
                return int(robot)
            case ["world", "sensing", robot] if robot.isdigit():
                return int(robot)
        return None

    def topic(self, key: str) -> str:
        """The MCAP topic of one of this run's keys: the key without ``swarm/<run>``
        (``/world/state``, ``/agent/3/command``), the same in every run (docs/trace-format.md)."""
        if not key.startswith(self.prefix + "/"):
            raise ValueError(f"{key!r} is not a key of run {self.run!r}")
        return key[len(self.prefix) :]

    def kind_of(self, key: str) -> str | None:
        """The message kind a key carries (``state``, ``sensing``, ...), or None if foreign."""
        if not key.startswith(self.prefix + "/"):
            return None
        parts = key[len(self.prefix) + 1 :].split("/")
        match parts:
            case ["world", "state"]:
                return "state"
            case ["world", "obstacles"]:
                return "obstacles"
            case ["world", "sensing", robot] if _robot_index(robot):
                return "sensing"
            case ["agent", robot, ("repulsion" | "command") as kind] if _robot_index(robot):
                return kind
            case ["coordinator", "rk"]:
                return "rk"
            case ["world", "end"]:
                return "end"
            case ["world" | "coordinator" | "recorder", "tally"]:
                return "tally"
            case ["agent", robot, "tally"] if _robot_index(robot):
                return "tally"
            case ["world", "fault"]:
                return "fault"
            case ["agent", robot, "fault"] if _robot_index(robot):
                return "fault"
            case ["world" | "coordinator", "net"]:
                return "net"
            case ["agent", robot, "net"] if _robot_index(robot):
                return "net"
            case ["viz", "scene"]:
                return "scene"
        return None


def topic_kind(topic: str) -> tuple[str | None, str | None]:
    """(run id, message kind) of an MCAP topic. A stable topic (``/world/state``, trace
    format 3) names no run: None; the run-id topic of a format-2 trace
    (``swarm/<run>/world/state``) does. The kind is None for a topic that is no key's."""
    if topic.startswith("/"):
        return None, Keys("_").kind_of(f"{ROOT}/_{topic}")
    parts = topic.split("/")
    if len(parts) < 3 or parts[0] != ROOT or not valid_run_id(parts[1]):
        return None, None
    return parts[1], Keys(parts[1]).kind_of(topic)
