"""The channel model's spec: what a ``[network]`` key or a ``--latency`` flag says about a link.

Parsing only, no draws: the model that turns a spec into per-message decisions is
:mod:`swarm.channel.model` (docs/latency.md, "The channel model").
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

CHANNELS = ("state", "repulsion", "rk", "command")
CHANNEL_IDS = {name: i for i, name in enumerate(CHANNELS)}
DISTRIBUTIONS = ("uniform", "normal", "exp")

# Delays in seconds become whole ticks by rounding to the nearest tick, half up. The slack
# keeps e.g. 0.07 / 0.01 = 7.000000000000001 or a float 4.4999999999 from a sum on the
# intended side of the boundary.
ROUNDING_SLACK = 1e-9

Unit = Literal["s", "ticks"]
Distribution = Literal["uniform", "normal", "exp"]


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
class LinkSpec:
    """One link's behaviour: delay + jitter (by distribution) and loss."""

    delay: Quantity = ZERO
    jitter: Quantity = ZERO
    distribution: Distribution = "uniform"
    loss: Loss | None = None

    @property
    def perfect(self) -> bool:
        """No delay, no jitter, no loss: the receiver sees every message in its own tick."""
        return self.delay.value == 0.0 and self.jitter.value == 0.0 and self.loss is None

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
        DELAY, JITTER := NUMBER ("ms" | "s" | "ticks" | "tick")   (or a bare 0)
        LOSS  := PROB | "ge:" PROB "/" PROB ["/" PROB "/" PROB]
        PROB  := NUMBER ["%"]

    e.g. ``50ms+-10ms,loss=2%``, ``3ticks``, ``20ms+-5ms:normal``, ``loss=ge:0.05/0.5``.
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
    for item in (part.strip() for part in raw.split(",")):
        if not item:
            raise SpecError(f"empty item in {raw!r}")
        if item.startswith("loss"):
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
    return LinkSpec(base, jitter, distribution, loss)


def parse_link_key(key: str) -> tuple[str, int | None]:
    """``CHANNEL`` or ``CHANNEL@ROBOT`` -> (channel, robot or None)."""
    name, sep, robot = key.strip().partition("@")
    if name not in CHANNELS:
        raise SpecError(f"unknown channel {name!r} (channels: {', '.join(CHANNELS)})")
    if not sep:
        return name, None
    if not robot.isdigit():
        raise SpecError(f"bad robot {robot!r} in {key!r}: expected CHANNEL@N with N >= 0")
    return name, int(robot)


def parse_latency(text: str) -> tuple[str, LinkSpec]:
    """One ``--latency CHANNEL[@ROBOT]=SPEC`` flag -> (link key, spec). Raises SpecError."""
    key, sep, spec = text.partition("=")
    if not sep:
        raise SpecError("expected CHANNEL=SPEC or CHANNEL@ROBOT=SPEC, e.g. state=50ms+-10ms")
    channel, robot = parse_link_key(key)
    link = channel if robot is None else f"{channel}@{robot}"
    return link, parse_spec(spec)
