"""The run's configuration: what every node of one run must agree on, served by the world."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, get_args

from swarm.config.scenario import LoadedScenario, Scenario, ScenarioError, validate_scenario

Mode = Literal["lockstep", "realtime"]
MODES: tuple[str, ...] = get_args(Mode)


class RunConfigError(ValueError):
    """A run configuration that does not validate; str() is the one-line reason."""


@dataclass(frozen=True)
class RunConfig:
    """What every node must agree on; the world serves it on ``world/config``."""

    loaded: LoadedScenario
    mode: Mode
    speed: float  # realtime: sim seconds per wall second
    agent_rate: float  # realtime: agent control rate, Hz of sim time
    coordinator_rate: float  # realtime: coordinator rate, Hz of sim time
    peer_timeout: float  # wall seconds a running node waits for a peer before it gives up
    recorder: bool  # whether the world waits for a recorder
    # lockstep: the world holds each tick's state until t0 + k * dt / speed (a live view at
    # --speed); realtime is always paced
    paced: bool = False

    @property
    def scenario(self) -> Scenario:
        return self.loaded.scenario

    def to_body(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario.model_dump(mode="json"),
            "source": self.loaded.source,
            "text": self.loaded.text,
            "mode": self.mode,
            "speed": self.speed,
            "agent_rate": self.agent_rate,
            "coordinator_rate": self.coordinator_rate,
            "peer_timeout": self.peer_timeout,
            "recorder": self.recorder,
            "paced": self.paced,
        }

    @staticmethod
    def from_body(body: dict[str, Any]) -> RunConfig:
        try:
            scenario = validate_scenario(body["scenario"], "world/config")
            loaded = LoadedScenario(scenario, str(body["source"]), str(body["text"]))
            config = RunConfig(
                loaded,
                body["mode"],
                float(body["speed"]),
                float(body["agent_rate"]),
                float(body["coordinator_rate"]),
                float(body["peer_timeout"]),
                bool(body["recorder"]),
                bool(body.get("paced", False)),
            )
        except (KeyError, TypeError, ValueError, ScenarioError) as exc:
            raise RunConfigError(f"bad run configuration from the world: {exc}") from None
        if config.mode not in MODES:
            raise RunConfigError(f"bad run configuration: mode {config.mode!r}")
        return config
