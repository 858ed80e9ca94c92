"""Scenarios: TOML files validated into frozen models.

A scenario is data. Every controller parameter of Table I, every parameter the paper leaves
open, the robots, obstacles, target, step and integrator live here with documented defaults
(see docs/model.md). Loading never raises anything but :class:`ScenarioError`, whose message
is one line naming the file, the field and the reason.
"""

from __future__ import annotations

import difflib
import itertools
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, cast, get_args

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    Strict,
    ValidationError,
    field_validator,
    model_validator,
)

from swarm.config.bounds import MAX_ROBOTS, MAX_TICKS
from swarm.config.channel import (
    LINK_CHANNELS,
    SpecError,
    parse_latency,
    parse_link_key,
    parse_range_loss,
    parse_spec,
)

BUILTIN_PACKAGE = "swarm.config.scenarios"

# Strict: a TOML string or boolean is not a number (lax pydantic would read "12" or true as
# one). Finite: TOML allows inf and nan, which would only fail later, deep in the loop.
Number = Annotated[float, Strict(), Field(allow_inf_nan=False)]
Vec2 = tuple[Number, Number]
Waypoint = tuple[Number, Number, Number]  # (t [s], x [m], y [m])
NonNegative = Annotated[float, Strict(), Field(ge=0.0, allow_inf_nan=False)]
Positive = Annotated[float, Strict(), Field(gt=0.0, allow_inf_nan=False)]


def doc(default: Any, unit: str, text: str) -> Any:
    """A field's default with its unit and meaning: docs/scenarios.md's reference is
    generated from them (swarm/config/scenario_doc.py)."""
    return Field(default, description=text, json_schema_extra={"unit": unit})


class ScenarioError(Exception):
    """A scenario that cannot be used; str() is the one-line message for the user."""

    def __init__(self, source: str, field: str, reason: str) -> None:
        self.source, self.field, self.reason = source, field, reason
        super().__init__(f"{source}: {field}: {reason}")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class Meta(_Strict):
    name: str = doc("unnamed", "", "the run's name: trace file and run id default to it")
    description: str = doc("", "", "one line for `swarm scenarios`")


class Sim(_Strict):
    dt: Positive = doc(0.01, "s", "time step of eq. 1 and of every node's tick")
    duration: Positive = doc(600.0, "s", "simulated time; the run has duration / dt ticks")
    integrator: Literal["zoh", "semi_implicit_euler", "explicit_euler"] = doc(
        "zoh", "", "eq. 1's integration: the exact zero-order hold, or an Euler scheme"
    )

    @model_validator(mode="after")
    def _countable(self) -> Sim:
        if not math.isfinite(self.duration / self.dt):
            raise ValueError(f"duration / dt ({self.duration} / {self.dt}) is not a finite count")
        if round(self.duration / self.dt) > MAX_TICKS:
            raise ValueError(
                f"duration / dt = {self.duration / self.dt:.3g} ticks; at most {MAX_TICKS:,} "
                "(hours of lockstep run: a smaller dt or a shorter duration?)"
            )
        return self


class Controller(_Strict):
    """Table I (decimal commas read as points) plus what the paper omits."""

    r1_alpha: Positive = doc(10.0, "m", "r_1^alpha: below it (eq. 20) the links break: split")
    r0_alpha: Positive = doc(20.0, "m", "r_0^alpha: the desired neighbour distance in free space")
    k_iv_j: NonNegative = doc(1.0, "", "k_iv^j: velocity consensus gain between neighbours")
    k_ip_1j: Positive = doc(50.0, "", "k_ip^1j: the neighbour potential's first gain (eq. 17)")
    k_ip_2j: Positive = doc(1.2, "", "k_ip^2j: the neighbour potential's second gain (eq. 17)")
    r_beta: Positive = doc(30.0, "m", "r^beta: obstacle sensing range")
    k_ip_o: NonNegative = doc(100.0, "", "k_ip^o: obstacle repulsion gain (eq. 12)")
    k_ip_delta: NonNegative = doc(1.0, "", "k_delta: eq. 12's linear term k_delta (r^beta - d)")
    r_tau: Positive = doc(
        50.0, "m", "r^tau: target radius; the analysis counts the target reached within it"
    )
    k_ip_t: NonNegative = doc(1.6, "", "k_ip^t: target position gain (eq. 24)")
    k_iv_t: NonNegative = doc(0.9, "", "k_iv^t: target velocity gain (eq. 24)")
    # Not in the paper: see docs/model.md.
    k_iv_o: NonNegative = doc(
        1.0, "", "k_iv^o: obstacle velocity damping (eq. 9; not in the paper)"
    )
    c: NonNegative = doc(1.0, "", "c of eq. 19's mean repulsion (not in the paper)")
    target_gain: Literal["scaled", "literal"] = doc(
        "scaled", "", "eq. 24's k_t: k_ip^t r_0/r_k (scaled) or k_ip^t/r_k as printed (literal)"
    )

    @model_validator(mode="after")
    def _ranges_ordered(self) -> Controller:
        if self.r1_alpha >= self.r0_alpha:
            raise ValueError(
                f"r1_alpha ({self.r1_alpha}) must be smaller than r0_alpha ({self.r0_alpha})"
            )
        return self


class Robots(_Strict):
    mass: Positive = doc(1.0, "kg", "every robot's mass m (eq. 1)")
    positions: list[Vec2] = Field(
        description="[[x, y], ...]: one start position per robot, at least 2",
        json_schema_extra={"unit": "m"},
    )
    velocities: list[Vec2] | None = doc(None, "m/s", "[[vx, vy], ...] start velocities (0)")

    @model_validator(mode="after")
    def _shapes(self) -> Robots:
        if len(self.positions) > MAX_ROBOTS:
            raise ValueError(f"at most {MAX_ROBOTS} robots (each is an OS process), "
                             f"got {len(self.positions)}")  # fmt: skip
        if len(self.positions) < 2:
            raise ValueError(f"need at least 2 robots, got {len(self.positions)}")
        if self.velocities is not None and len(self.velocities) != len(self.positions):
            raise ValueError(
                f"{len(self.velocities)} velocities for {len(self.positions)} positions"
            )
        return self


class Mover(_Strict):
    """A point that is stationary, moves with constant velocity, or follows waypoints.

    With ``waypoints`` ([t, x, y] rows, t strictly increasing) the point is held at the
    first waypoint before its time, moves piecewise linearly, and stops at the last one.
    """

    position: Vec2 | None = doc(None, "m", "[x, y] at t = 0 (or give waypoints)")
    velocity: Vec2 = doc((0.0, 0.0), "m/s", "[vx, vy], constant")
    waypoints: list[Waypoint] | None = doc(
        None, "s, m", "[[t, x, y], ...]: t strictly increasing, at least 2 rows"
    )

    @model_validator(mode="after")
    def _one_motion(self) -> Mover:
        if self.waypoints is None:
            if self.position is None:
                raise ValueError("needs a position or waypoints")
            return self
        if self.position is not None or self.velocity != (0.0, 0.0):
            raise ValueError("give either position/velocity or waypoints, not both")
        if len(self.waypoints) < 2:
            raise ValueError("waypoints need at least 2 rows of [t, x, y]")
        times = [w[0] for w in self.waypoints]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError("waypoint times must be strictly increasing")
        return self


class World(_Strict):
    # Robots and obstacles are points in the paper; this is the distance below which the
    # analysis counts a collision and below which a start position is refused.
    collision_radius: NonNegative = doc(
        1.0, "m", "closer than this is a collision (analysis) and a refused start"
    )


class Trace(_Strict):
    # Period of the foxglove.SceneUpdate channel; the data channels carry every tick.
    scene_period: Positive = doc(0.5, "s", "period of the trace's foxglove.SceneUpdate channel")


class Network(BaseModel):
    """The ``[network]`` table: the channel model (swarm/channel/model.py, docs/latency.md).

    Besides the named fields, every key is a link: ``CHANNEL`` (all robots) or
    ``"CHANNEL@N"`` (robot N only, replacing the channel's spec for it), or for the
    neighbour channel ``"neighbour@I:J"`` (robot I's view of robot J), with a spec string in
    the grammar of ``--latency``, e.g. ``state = "50ms+-10ms,loss=2%"``.
    """

    # Link keys are not fixed names ("state@3"), so they are extras, each checked below.
    model_config = ConfigDict(extra="allow", frozen=True)

    seed: Annotated[int, Strict(), Field(ge=0, lt=2**64)] = doc(
        0, "", "seed of the channel model's draws"
    )
    compensate: Annotated[bool, Strict()] = doc(
        False, "", "agents predict stale neighbour states forward (docs/latency.md)"
    )
    comm_range: Positive | None = doc(
        None, "m", "robot i hears robot j only while they are this close at the sending tick"
    )
    range_loss: str | None = doc(
        None, "", "neighbour loss by distance: linear:START:END or logdistance:D50:N:SIGMA"
    )
    max_age: Positive | None = doc(
        None, "s", "a neighbour state held longer than this is no neighbour (no alpha-link)"
    )

    @field_validator("range_loss")
    @classmethod
    def _range_loss_parses(cls, value: str | None) -> str | None:
        if value is not None:
            try:
                parse_range_loss(value)
            except SpecError as exc:
                raise ValueError(str(exc)) from None
        return value

    @model_validator(mode="after")
    def _links_parse(self) -> Network:
        for key, value in (self.model_extra or {}).items():
            try:
                parse_link_key(key)
            except SpecError as exc:
                if key.partition("@")[0] in LINK_CHANNELS:  # a link, badly addressed
                    raise ValueError(str(exc)) from None
                raise ValueError(
                    f"{key}: unknown key (expected seed, compensate, comm_range, range_loss, "
                    "max_age, or a link: state, repulsion, rk, command, neighbour, CHANNEL@N "
                    "or neighbour@I:J)"
                ) from None
            if not isinstance(value, str):
                raise ValueError(f"{key}: expected a spec string, got {type(value).__name__}")
            try:
                parse_spec(value)
            except SpecError as exc:
                raise ValueError(f"{key} = {value!r}: {exc}") from None
        return self

    @property
    def links(self) -> dict[str, str]:
        return dict(sorted((self.model_extra or {}).items()))


class Scenario(_Strict):
    meta: Meta = Meta()
    sim: Sim = Sim()
    controller: Controller = Controller()
    world: World = World()
    trace: Trace = Trace()
    robots: Robots
    obstacles: list[Mover] = []
    target: Mover
    network: Network = Network()

    @model_validator(mode="after")
    def _network_robots(self) -> Scenario:
        for key in self.network.links:
            for robot in parse_link_key(key).robots:
                if robot >= self.n_robots:
                    raise ValueError(
                        f"network.{key}: robot {robot} is not in this run of {self.n_robots} robots"
                    )
        return self

    @model_validator(mode="after")
    def _starts_clear(self) -> Scenario:
        radius = self.world.collision_radius
        starts = self.robots.positions
        for o, obstacle in enumerate(self.obstacles):
            # _one_motion guarantees a position whenever there are no waypoints.
            op = (
                cast(Vec2, obstacle.position)
                if obstacle.waypoints is None
                else obstacle.waypoints[0][1:]
            )
            for i, p in enumerate(starts):
                if math.dist(p, op) <= radius:
                    raise ValueError(
                        f"robot {i} starts {math.dist(p, op):.3g} m from obstacle {o}, "
                        f"within the collision radius {radius}"
                    )
        for i, p in enumerate(starts):
            for j in range(i):
                if math.dist(p, starts[j]) <= radius:
                    raise ValueError(
                        f"robots {j} and {i} start within the collision radius {radius}"
                    )
        return self

    @property
    def n_robots(self) -> int:
        return len(self.robots.positions)

    @property
    def n_ticks(self) -> int:
        return round(self.sim.duration / self.sim.dt)


@dataclass(frozen=True)
class LoadedScenario:
    """A validated scenario together with where it came from (for the trace attachment)."""

    scenario: Scenario
    source: str
    text: str


def builtin_names() -> list[str]:
    files = resources.files(BUILTIN_PACKAGE).iterdir()
    return sorted(f.name.removesuffix(".toml") for f in files if f.name.endswith(".toml"))


def builtin_path(name: str) -> str:
    """Where the built-in scenario ``name``'s file is (to copy or read it)."""
    return str(resources.files(BUILTIN_PACKAGE) / f"{name}.toml")


def builtin_text(name: str) -> str:
    """A built-in scenario's TOML, as shipped; ScenarioError if there is no such built-in."""
    if name not in builtin_names():
        known = ", ".join(builtin_names())
        raise ScenarioError(name, "scenario", f"no such built-in (built-ins: {known})")
    return (resources.files(BUILTIN_PACKAGE) / f"{name}.toml").read_text(encoding="utf-8")


def _read_source(name_or_path: str) -> tuple[str, str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        try:
            return str(path), path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ScenarioError(str(path), "file", exc.strerror or str(exc)) from None
        except UnicodeDecodeError as exc:
            raise ScenarioError(str(path), "file", f"not UTF-8 text (byte {exc.start})") from None
    if name_or_path in builtin_names():
        return name_or_path, builtin_text(name_or_path)
    known = ", ".join(builtin_names())
    raise ScenarioError(name_or_path, "scenario", f"no such file or built-in (built-ins: {known})")


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``SECTION.KEY=VALUE``; VALUE is TOML, and a bare word is taken as a string."""
    if "=" not in text:
        raise ScenarioError("--set", text, "expected SECTION.KEY=VALUE")
    dotted, raw = text.split("=", 1)
    path = [part.strip() for part in dotted.split(".")]
    if len(path) < 2 or not all(path):
        raise ScenarioError("--set", dotted, "expected SECTION.KEY")
    try:
        value = tomllib.loads(f"value = {raw}")["value"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return path, value


def _apply_override(data: dict[str, Any], path: list[str], value: Any) -> None:
    node: Any = data
    for i, part in enumerate(path[:-1]):
        if isinstance(node, list):
            try:
                node = node[int(part)]
            except (ValueError, IndexError):
                raise ScenarioError("--set", ".".join(path[: i + 1]), "no such entry") from None
            continue
        node = node.setdefault(part, {})
        if not isinstance(node, dict | list):
            raise ScenarioError("--set", ".".join(path[: i + 1]), "is not a table")
    if isinstance(node, list):
        raise ScenarioError("--set", ".".join(path), "cannot set a whole list entry")
    node[path[-1]] = value


def _format_location(loc: tuple[Any, ...]) -> str:
    return ".".join(str(part) for part in loc) or "scenario"


def scaled_positions(
    positions: list[Vec2], n: int, spacing: float, keep_clear: list[Vec2], clearance: float
) -> list[Vec2]:
    """Deterministic start positions for ``n`` robots near the original start.

    The first ``min(n, len(positions))`` robots keep their places. Extra robots go on a
    Vogel (sunflower) spiral around the original centroid, skipping points closer than
    ``spacing`` to another robot or ``clearance`` to an obstacle, so the start stays valid.
    """
    kept = [tuple(map(float, p)) for p in positions[:n]]
    if n <= len(kept):
        return kept  # type: ignore[return-value]
    cx = sum(p[0] for p in positions) / len(positions)
    cy = sum(p[1] for p in positions) / len(positions)
    golden_angle = math.pi * (3.0 - math.sqrt(5.0))
    k = 0
    while len(kept) < n:
        if k > 100 * n + 10_000:  # e.g. a clearance so large that no spiral point clears it
            raise ScenarioError(
                "--robots", "robots", f"cannot place {n} robots clear of the obstacles"
            )
        radius = spacing * math.sqrt(k + 0.5)
        point = (cx + radius * math.cos(k * golden_angle), cy + radius * math.sin(k * golden_angle))
        k += 1
        if any(math.dist(point, q) < spacing for q in kept):
            continue
        if any(math.dist(point, q) <= clearance for q in keep_clear):
            continue
        kept.append(point)
    return kept  # type: ignore[return-value]


def _scale_robots(data: dict[str, Any], n: int) -> None:
    robots = data.get("robots")
    if not isinstance(robots, dict) or not isinstance(robots.get("positions"), list):
        return  # validation reports the missing robots
    if n < 2:
        raise ScenarioError("--robots", "robots", f"need at least 2 robots, got {n}")
    if n > MAX_ROBOTS:
        raise ScenarioError(
            "--robots",
            "robots",
            f"at most {MAX_ROBOTS} robots, got {n} "
            "(each is an OS process, and the start placement is O(N^2))",
        )
    controller = data.get("controller", {})
    spacing = float(controller.get("r1_alpha", Controller().r1_alpha))
    obstacle_points: list[Vec2] = []
    for obstacle in data.get("obstacles", []):
        if isinstance(obstacle, dict):
            point = obstacle.get("position") or (obstacle.get("waypoints") or [[0, 0, 0]])[0][1:]
            obstacle_points.append(tuple(point))
    clearance = float(controller.get("r_beta", Controller().r_beta))
    given = len(robots["positions"])
    robots["positions"] = scaled_positions(
        robots["positions"], n, spacing, obstacle_points, clearance
    )
    velocities = robots.get("velocities")
    # Only a consistent list is resized; otherwise validation reports the file's mismatch.
    if isinstance(velocities, list) and len(velocities) == given:
        robots["velocities"] = (velocities + [[0.0, 0.0]] * n)[:n]


def load_scenario(
    name_or_path: str,
    overrides: list[str] | tuple[str, ...] = (),
    robots: int | None = None,
    duration: float | None = None,
) -> LoadedScenario:
    """Load, override, scale and validate a scenario. Raises only ScenarioError."""
    source, text = _read_source(name_or_path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "toml", str(exc)) from None
    flags: dict[str, str] = {}  # dotted key -> the flag that set it, to blame on a bad value
    for override in overrides:
        path, value = parse_override(override)
        _apply_override(data, path, value)
        flags[".".join(path)] = f"--set {override}"
    if duration is not None:
        _apply_override(data, ["sim", "duration"], duration)
        flags["sim.duration"] = f"--duration {duration:g}"
    if robots is not None:
        try:
            _scale_robots(data, robots)
        except (TypeError, ValueError, IndexError, AttributeError):
            # Scaling reads robots, controller and obstacles before validation; if they are
            # malformed, validation names the field (and if it does not, this is a bug).
            validate_scenario(data, source)
            raise
    try:
        return LoadedScenario(validate_scenario(data, source), source, text)
    except ScenarioError as exc:
        raise _blamed_on_flag(exc, flags) from None


def _blamed_on_flag(error: ScenarioError, flags: dict[str, str]) -> ScenarioError:
    """The error of a key a flag set (or of a part of its value) names that flag, not the
    file: ``--set controller.rzero=5`` is the flag's mistake."""
    for dotted, flag in flags.items():
        if error.field == dotted or error.field.startswith(dotted + "."):
            name, _, value = flag.partition(" ")
            inside = "" if error.field == dotted else f"{error.field}: "
            return ScenarioError(name, value, inside + error.reason)
    return error


def with_network_flags(
    loaded: LoadedScenario, latency: list[str] | tuple[str, ...] = (), seed: int | None = None
) -> LoadedScenario:
    """Apply ``--latency CHANNEL[@N]=SPEC`` (each replaces that key of ``[network]``) and
    ``--seed S``. A bad flag is a ScenarioError naming the flag, the spec and the reason."""
    if not latency and seed is None:
        return loaded
    scenario = loaded.scenario
    data = scenario.network.model_dump(mode="json")
    for text in latency:
        try:
            key, _ = parse_latency(text)
            for robot in parse_link_key(key).robots:
                if robot >= scenario.n_robots:
                    raise SpecError(
                        f"robot {robot} is not in this run of {scenario.n_robots} robots"
                    )
        except SpecError as exc:
            raise ScenarioError("--latency", text, str(exc)) from None
        data[key] = text.partition("=")[2].strip()
    if seed is not None:
        if not 0 <= seed < 2**64:
            raise ScenarioError("--seed", str(seed), "expected an integer in 0..2**64-1")
        data["seed"] = seed
    network = Network.model_validate(data)  # every part was checked above
    return LoadedScenario(scenario.model_copy(update={"network": network}), loaded.source,
                          loaded.text)  # fmt: skip


def validate_scenario(data: dict[str, Any], source: str = "scenario") -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        # an unknown key first: with a misspelt section, the "missing" error of the one
        # meant is only its echo ([robot] for [robots])
        error = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
        loc = tuple(error["loc"])
        field = _format_location(loc)
        reason = error["msg"].removeprefix("Value error, ")
        if error["type"] == "extra_forbidden":
            reason = unknown_key_reason(str(loc[-1]), _model_at(loc[:-1]))
        elif error["type"] in ("model_type", "dict_type") and isinstance(error["input"], list):
            reason = f"a table, not an array of tables: write [{field}] once, not [[{field}]]"
        elif error["type"] == "list_type" and isinstance(error["input"], dict):
            reason = f"an array of tables: write [[{field}]] once per entry, not [{field}]"
        raise ScenarioError(source, field, reason) from None


def _model_at(loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The model whose table is at ``loc`` of a scenario (list indices skipped), if any."""
    model: type[BaseModel] | None = Scenario
    for part in loc:
        if isinstance(part, int):
            continue  # an entry of an array of tables: its model is the list's
        if model is None or part not in model.model_fields:
            return None
        model = _inner_model(model.model_fields[part].annotation)
    return model


def _inner_model(annotation: Any) -> type[BaseModel] | None:
    """The model in ``X``, ``list[X]``, ``X | None`` or ``Annotated[X, ...]``."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for argument in get_args(annotation):
        found = _inner_model(argument)
        if found is not None:
            return found
    return None


def unknown_key_reason(key: str, model: type[BaseModel] | None) -> str:
    """ "unknown key", with the nearest valid key and all of them when they are known."""
    if model is None:
        return "unknown key"
    valid = list(model.model_fields)
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]}?" if close else ""
    return f"unknown key{hint} (valid keys: {', '.join(valid)})"
