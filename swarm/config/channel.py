"""The channel model's spec: what a ``[network]`` key or a ``--latency`` flag says about a link.

Parsing only, no draws: the model that turns a spec into per-message decisions is
:mod:`swarm.channel.model` (docs/latency.md, "The channel model").
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

# One link per robot on each of these: robot i's copy of the state, its repulsion at the
# coordinator, its copy of r_k, its command at the world.
CHANNELS = ("state", "repulsion", "rk", "command")
# One link per ordered pair (i, j), i != j: what robot i holds of robot j's p_j, v_j.
NEIGHBOUR = "neighbour"
LINK_CHANNELS = (*CHANNELS, NEIGHBOUR)
# Part of every draw's key: a channel's id never changes (neighbour is the last one added).
CHANNEL_IDS = {name: i for i, name in enumerate(LINK_CHANNELS)}
DISTRIBUTIONS = ("uniform", "normal", "exp")
BLACKOUT_LENGTHS = ("exp", "fixed")

# Delays in seconds become whole ticks by rounding to the nearest tick, half up. The slack
# keeps e.g. 0.07 / 0.01 = 7.000000000000001 or a float 4.4999999999 from a sum on the
# intended side of the boundary.
ROUNDING_SLACK = 1e-9

Unit = Literal["s", "ticks"]
Distribution = Literal["uniform", "normal", "exp"]
BlackoutLength = Literal["exp", "fixed"]


class SpecError(ValueError):
    """A channel spec that cannot be used; str() is the reason, one line."""


@dataclass(frozen=True)
class Quantity:
    """A duration in seconds or in ticks of sim time."""

    value: float
    unit: Unit

    def ticks(self, dt: float) -> float:
        return self.value if self.unit == "ticks" else self.value / dt

    def seconds(self, dt: float) -> float:
        return self.value * dt if self.unit == "ticks" else self.value


ZERO = Quantity(0.0, "ticks")


@dataclass(frozen=True)
class Bernoulli:
    """Each message is lost independently with probability ``p``."""

    p: float

    @property
    def rate(self) -> float:
        return self.p


@dataclass(frozen=True)
class GilbertElliott:
    """Bursty loss: a two-state Markov chain per link, stepped once per tick.

    ``p_gb``: P(good -> bad) per tick; ``p_bg``: P(bad -> good). In the good state a message
    is lost with probability ``loss_good``, in the bad state with ``loss_bad``. Each link
    starts in the good state before tick 0.
    """

    p_gb: float
    p_bg: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    @property
    def bad_fraction(self) -> float:
        """The stationary probability of the bad state (0 if the chain never moves)."""
        total = self.p_gb + self.p_bg
        return 0.0 if total == 0.0 else self.p_gb / total

    @property
    def rate(self) -> float:
        """The stationary loss rate."""
        bad = self.bad_fraction
        return (1.0 - bad) * self.loss_good + bad * self.loss_bad


Loss = Bernoulli | GilbertElliott


@dataclass(frozen=True)
class Blackout:
    """Outages of a link: while it is up, one begins in a tick with the probability of a
    Poisson process of ``rate`` per second (``rate_unit`` "s") or per tick of sim time; it
    lasts ``duration``, exponentially distributed with that mean or ``fixed``, at least one
    tick. Every message sent while the link is down is lost."""

    rate: float
    rate_unit: Unit
    duration: Quantity
    length: BlackoutLength = "exp"

    def onset_probability(self, dt: float) -> float:
        """P(an outage begins in a tick of an up link) = 1 - exp(-rate * dt)."""
        per_tick = self.rate * dt if self.rate_unit == "s" else self.rate
        return -math.expm1(-per_tick)


@dataclass(frozen=True)
class LinkSpec:
    """One link's behaviour: delay + jitter (by distribution), loss and blackouts."""

    delay: Quantity = ZERO
    jitter: Quantity = ZERO
    distribution: Distribution = "uniform"
    loss: Loss | None = None
    blackout: Blackout | None = None

    @property
    def perfect(self) -> bool:
        """No delay, no jitter, no loss: the receiver sees every message in its own tick."""
        return (
            self.delay.value == 0.0
            and self.jitter.value == 0.0
            and self.loss is None
            and self.blackout is None
        )

    @property
    def has_jitter(self) -> bool:
        return self.jitter.value > 0.0


PERFECT = LinkSpec()

_NUMBER = r"[0-9]+(?:\.[0-9]*)?(?:[eE][-+]?[0-9]+)?|\.[0-9]+(?:[eE][-+]?[0-9]+)?"
_QUANTITY = re.compile(rf"^({_NUMBER})\s*(ms|s|ticks|tick)?$")
_UNIT_SCALE = {"ms": (1e-3, "s"), "s": (1.0, "s"), "ticks": (1.0, "ticks"), "tick": (1.0, "ticks")}


def _quantity(text: str, what: str) -> Quantity:
    match = _QUANTITY.match(text.strip())
    if match is None:
        raise SpecError(f"bad {what} {text.strip()!r}: expected a number with ms, s or ticks")
    number, unit = float(match.group(1)), match.group(2)
    if unit is None:
        if number != 0.0:
            raise SpecError(f"{what} {text.strip()!r} needs a unit: ms, s or ticks")
        return ZERO
    scale, kind = _UNIT_SCALE[unit]
    value = number * scale
    if not math.isfinite(value):
        raise SpecError(f"{what} {text.strip()!r} is not finite")
    return Quantity(value, kind)  # type: ignore[arg-type]


def _probability(text: str, what: str) -> float:
    raw = text.strip()
    percent = raw.endswith("%")
    number = raw[:-1].strip() if percent else raw
    if not re.fullmatch(_NUMBER, number):
        raise SpecError(f"bad {what} {raw!r}: expected a probability like 0.02 or 2%")
    value = float(number) / (100.0 if percent else 1.0)
    if not 0.0 <= value <= 1.0:
        raise SpecError(f"{what} {raw!r} is outside 0..1 (0%..100%)")
    return value


def _loss(text: str) -> Loss:
    raw = text.strip()
    if not raw.startswith("ge:"):
        return Bernoulli(_probability(raw, "loss"))
    parts = raw[3:].split("/")
    if len(parts) not in (2, 4):
        raise SpecError(
            f"bad loss {raw!r}: Gilbert-Elliott is ge:P_GB/P_BG or ge:P_GB/P_BG/LOSS_G/LOSS_B"
        )
    names = ("p_good->bad", "p_bad->good", "loss in good", "loss in bad")
    values = [_probability(part, name) for part, name in zip(parts, names, strict=False)]
    return GilbertElliott(*values)


_RATE = re.compile(rf"^({_NUMBER})\s*/\s*(s|ticks|tick)$")


def _blackout(text: str) -> Blackout:
    """``RATE/s:DURATION[:exp|fixed]`` or ``RATE/tick:...``."""
    raw = text.strip()
    parts = [part.strip() for part in raw.split(":")]
    if len(parts) not in (2, 3):
        raise SpecError(
            f"bad blackout {raw!r}: expected RATE/s:DURATION[:exp|fixed], e.g. 0.05/s:2s"
        )
    rate = _RATE.match(parts[0])
    if rate is None:
        raise SpecError(f"bad blackout rate {parts[0]!r}: expected a number per s or per tick")
    value = float(rate.group(1))
    if not math.isfinite(value):
        raise SpecError(f"blackout rate {parts[0]!r} is not finite")
    duration = _quantity(parts[1], "blackout duration")
    if duration.value <= 0.0:
        raise SpecError(f"blackout duration {parts[1]!r} must be more than 0")
    named = parts[2] if len(parts) == 3 else "exp"
    if named not in BLACKOUT_LENGTHS:
        raise SpecError(f"unknown blackout length {named!r} (use {', '.join(BLACKOUT_LENGTHS)})")
    length: BlackoutLength = "fixed" if named == "fixed" else "exp"
    unit: Unit = "s" if rate.group(2) == "s" else "ticks"
    return Blackout(value, unit, duration, length)


def _delay(text: str) -> tuple[Quantity, Quantity, Distribution]:
    body, _, distribution = text.partition(":")
    distribution = distribution.strip() or "uniform"
    if distribution not in DISTRIBUTIONS:
        raise SpecError(
            f"unknown jitter distribution {distribution!r} (use {', '.join(DISTRIBUTIONS)})"
        )
    base, sep, jitter = body.replace("±", "+-").partition("+-")
    delay = _quantity(base, "delay")
    spread = _quantity(jitter, "jitter") if sep else ZERO
    if ":" in text and not sep:
        raise SpecError(f"{text.strip()!r}: a jitter distribution needs a jitter (+-J)")
    return delay, spread, distribution  # type: ignore[return-value]


def parse_spec(text: str) -> LinkSpec:
    """Parse a link spec.

    Grammar (items separated by commas, each at most once)::

        SPEC  := "none" | ITEM ("," ITEM)*
        ITEM  := DELAY ["+-" JITTER] [":" ("uniform" | "normal" | "exp")] | "loss=" LOSS
               | "blackout=" RATE ":" DURATION [":" ("exp" | "fixed")]
        DELAY, JITTER, DURATION := NUMBER ("ms" | "s" | "ticks" | "tick")   (or a bare 0)
        LOSS  := PROB | "ge:" PROB "/" PROB ["/" PROB "/" PROB]
        PROB  := NUMBER ["%"]
        RATE  := NUMBER "/" ("s" | "tick" | "ticks")

    e.g. ``50ms+-10ms,loss=2%``, ``3ticks``, ``20ms+-5ms:normal``, ``loss=ge:0.05/0.5``,
    ``10ticks,blackout=0.05/s:2s``.
    """
    if not isinstance(text, str):
        raise SpecError(f"expected a spec string, got {type(text).__name__}")
    raw = text.strip()
    if not raw:
        raise SpecError("empty spec (use 'none' for a perfect link)")
    if raw == "none":
        return PERFECT
    delay: tuple[Quantity, Quantity, Distribution] | None = None
    loss: Loss | None = None
    blackout: Blackout | None = None
    for item in (part.strip() for part in raw.split(",")):
        if not item:
            raise SpecError(f"empty item in {raw!r}")
        if item.startswith("blackout"):
            key, sep, value = item.partition("=")
            if key.strip() != "blackout" or not sep:
                raise SpecError(f"bad item {item!r}: expected blackout=RATE/s:DURATION")
            if blackout is not None:
                raise SpecError(f"{raw!r}: blackout is given twice")
            blackout = _blackout(value)
        elif item.startswith("loss"):
            key, sep, value = item.partition("=")
            if key.strip() != "loss" or not sep:
                raise SpecError(f"bad item {item!r}: expected loss=PROB or loss=ge:P/R")
            if loss is not None:
                raise SpecError(f"{raw!r}: loss is given twice")
            loss = _loss(value)
        else:
            if delay is not None:
                raise SpecError(f"{raw!r}: a delay is given twice")
            delay = _delay(item)
    base, jitter, distribution = delay or (ZERO, ZERO, "uniform")
    return LinkSpec(base, jitter, distribution, loss, blackout)


@dataclass(frozen=True)
class LinkKey:
    """Which links a key configures: ``CHANNEL`` (all), ``CHANNEL@I`` (robot I's; for the
    neighbour channel, every link into robot I) or ``neighbour@I:J`` (robot I's view of J)."""

    channel: str
    robot: int | None = None
    peer: int | None = None

    def __str__(self) -> str:
        if self.robot is None:
            return self.channel
        if self.peer is None:
            return f"{self.channel}@{self.robot}"
        return f"{self.channel}@{self.robot}:{self.peer}"

    @property
    def robots(self) -> tuple[int, ...]:
        """The robots it names, to check against the run's."""
        return tuple(r for r in (self.robot, self.peer) if r is not None)


def _robot(text: str, key: str) -> int:
    if not text.isdigit():
        raise SpecError(f"bad robot {text!r} in {key!r}: expected CHANNEL@N with N >= 0")
    return int(text)


def parse_link_key(key: str) -> LinkKey:
    """``CHANNEL``, ``CHANNEL@ROBOT`` or ``neighbour@ROBOT:PEER`` -> its LinkKey."""
    raw = key.strip()
    name, sep, robots = raw.partition("@")
    if name not in LINK_CHANNELS:
        raise SpecError(f"unknown channel {name!r} (channels: {', '.join(LINK_CHANNELS)})")
    if not sep:
        return LinkKey(name)
    robot, pair, peer = robots.partition(":")
    if not pair:
        return LinkKey(name, _robot(robot, raw))
    if name != NEIGHBOUR:
        raise SpecError(f"{raw!r}: only the neighbour channel has a link per pair (I:J)")
    receiver, sender = _robot(robot, raw), _robot(peer, raw)
    if receiver == sender:
        raise SpecError(f"{raw!r}: a robot has no link to itself")
    return LinkKey(name, receiver, sender)


def parse_latency(text: str) -> tuple[str, LinkSpec]:
    """One ``--latency CHANNEL[@ROBOT[:PEER]]=SPEC`` flag -> (link key, spec). Raises
    SpecError."""
    key, sep, spec = text.partition("=")
    if not sep:
        raise SpecError("expected CHANNEL=SPEC or CHANNEL@ROBOT=SPEC, e.g. state=50ms+-10ms")
    return str(parse_link_key(key)), parse_spec(spec)


# -- the neighbour channel's distance rules (network.range_loss) --------------------------


@dataclass(frozen=True)
class LinearRangeLoss:
    """P(lost) rises linearly from 0 at ``start`` m to 1 at ``end`` m."""

    start: float
    end: float


@dataclass(frozen=True)
class LogDistanceLoss:
    """Log-distance path loss with log-normal shadowing: the received power falls by
    10 n log10(d) dB, plus a normal shadowing of ``sigma_db`` dB per message; a message is
    lost below the receiver's threshold, which the mean power meets at ``d50`` m. Hence
    P(lost) = Phi(10 n log10(d / d50) / sigma_db): 1/2 at d50."""

    d50: float
    exponent: float
    sigma_db: float


RangeLoss = LinearRangeLoss | LogDistanceLoss
RANGE_LOSS_MODELS = ("linear", "logdistance")


def _positive_number(text: str, what: str, suffix: str, zero: bool = False) -> float:
    raw = text.strip()
    number = raw[: -len(suffix)].strip() if suffix and raw.endswith(suffix) else raw
    if not re.fullmatch(_NUMBER, number):
        raise SpecError(f"bad {what} {raw!r}: expected a number")
    value = float(number)
    if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not zero):
        raise SpecError(f"{what} {raw!r} must be a finite number {'>=' if zero else '>'} 0")
    return value


def parse_range_loss(text: str) -> RangeLoss:
    """``linear:START:END`` (m) or ``logdistance:D50:N:SIGMA`` (m, exponent, dB)."""
    if not isinstance(text, str):
        raise SpecError(f"expected a string, got {type(text).__name__}")
    model, _, rest = text.strip().partition(":")
    parts = rest.split(":") if rest else []
    if model == "linear" and len(parts) == 2:
        start = _positive_number(parts[0], "start distance", "m", zero=True)
        end = _positive_number(parts[1], "end distance", "m")
        if end <= start:
            raise SpecError(f"{text.strip()!r}: the end distance must lie beyond the start")
        return LinearRangeLoss(start, end)
    if model == "logdistance" and len(parts) == 3:
        return LogDistanceLoss(
            _positive_number(parts[0], "d50", "m"),
            _positive_number(parts[1], "path-loss exponent", ""),
            _positive_number(parts[2], "shadowing sigma", "dB"),
        )
    raise SpecError(
        f"bad range loss {text.strip()!r}: expected linear:START:END (m) or "
        "logdistance:D50:N:SIGMA (m, exponent, dB)"
    )
