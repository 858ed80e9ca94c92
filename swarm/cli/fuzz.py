"""``swarm fuzz``: random and adversarial messages on every key of a running swarm.

It sends only what a receiver must reject whatever its state (docs/reliability.md): random
bytes, msgpack that is no message, valid messages with one field of a wrong type, values
out of range or not finite, a sender that does not own the key, ticks past the run's last,
payloads over the run's size limit, and a flood of keys no node publishes. It never sends a
plausible impersonation (the right sender with the next tick), which only an ACL can stop.

Every put is ``CongestionControl.BLOCK`` (and reliable, Zenoh's default), so nothing is lost
on the way; at the end one query through the router to the world's queryable orders every
put before the next message the world sends. Prints one JSON line: the messages sent per key.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
import zenoh

from swarm.cli.args import endpoints_from_args, environment, run_from_args
from swarm.config.errors import EXIT_OK, UserError
from swarm.config.run import RunConfig, RunConfigError
from swarm.transport.runtime import Runtime
from swarm.wire.keys import Keys
from swarm.wire.members import COORDINATOR, RECORDER, WORLD, agent_name
from swarm.wire.messages import (
    COMPLETE,
    Command,
    End,
    Header,
    Message,
    Obstacles,
    Repulsion,
    Rk,
    Sensing,
    State,
    Tally,
    max_payload,
    to_wire,
)

FAR_TICK = 10**12  # past any run's last tick: "future" at every receiver


@dataclass(frozen=True)
class Target:
    """One key of the run and a valid message of its kind (which the fuzzer then breaks)."""

    key: str
    sample: Message


def targets(keys: Keys, n: int, m: int) -> list[Target]:
    def h(sender: str) -> Header:
        return Header(FAR_TICK, 1.0, sender, 1)

    zeros = np.zeros((n, 2))
    out = [
        Target(
            keys.state(),
            State(h(WORLD), zeros, zeros, zeros[0], zeros[0], np.zeros(0, dtype=np.int64)),
        ),
        Target(keys.obstacles(), Obstacles(h(WORLD), np.zeros((m, 2)), np.zeros((m, 2)))),
        Target(keys.end(), End(h(WORLD), 1, COMPLETE, True)),
        Target(keys.tally(WORLD), Tally(h(WORLD), {})),
        Target(keys.rk(), Rk(h(COORDINATOR), 20.0, 30.0, 1.0)),
        Target(keys.tally(COORDINATOR), Tally(h(COORDINATOR), {})),
        Target(keys.tally(RECORDER), Tally(h(RECORDER), {})),
    ]
    for i in range(n):
        agent = agent_name(i)
        one = np.zeros((1, 2))
        out += [
            Target(keys.sensing(i), Sensing(h(WORLD), i, np.zeros(1, dtype=np.int64), one, one)),
            Target(keys.command(i), Command(h(agent), i, np.zeros(2))),
            Target(keys.repulsion(i), Repulsion(h(agent), i, 0.0, 0.0, 1)),
            Target(keys.tally(agent), Tally(h(agent), {})),
        ]
    return out


class Fuzzer:
    """Seeded: the same seed gives the same messages."""

    def __init__(self, keys: Keys, n: int, m: int, seed: int) -> None:
        self.keys, self.n = keys, n
        self.rng = random.Random(seed)
        self.targets = targets(keys, n, m)
        self.limit = max_payload(n, m)
        self.cases: list[Callable[[], tuple[str, bytes]]] = [
            self.random_bytes, self.not_a_message, self.wrong_type, self.out_of_range,
            self.not_finite, self.wrong_sender, self.valid_but_far_ahead, self.unknown_key,
            self.wrong_version,
        ]  # fmt: skip

    def _target(self) -> Target:
        return self.rng.choice(self.targets)

    def _wire(self) -> tuple[str, dict[str, Any]]:
        target = self._target()
        return target.key, to_wire(target.sample)

    @staticmethod
    def _pack(data: Any) -> bytes:
        return bytes(msgpack.packb(data, use_bin_type=True))

    def random_bytes(self) -> tuple[str, bytes]:
        # 0xc1 is never used by msgpack: whatever follows, this is no msgpack
        return self._target().key, b"\xc1" + self.rng.randbytes(self.rng.randrange(64))

    def not_a_message(self) -> tuple[str, bytes]:
        value = self.rng.choice([[1, 2, 3], "state", 42, None, {"tick": "x"}, {"p": b"\x00"}])
        return self._target().key, self._pack(value)

    def wrong_type(self) -> tuple[str, bytes]:
        key, data = self._wire()
        name = self.rng.choice(sorted(data))
        data[name] = self.rng.choice([None, "x", [1.0], {"a": 1}, b"\x01\x02\x03", True])
        return key, self._pack(data)  # if it still decodes, its tick is past the run's last

    def wrong_version(self) -> tuple[str, bytes]:
        key, data = self._wire()
        data["ver"] = self.rng.choice([0, 1, 3, 999, -1])
        return key, self._pack(data)

    def out_of_range(self) -> tuple[str, bytes]:
        key, data = self._wire()
        huge = self.rng.choice([1e300, -1e300, 1e200, -2e151])  # beyond the 1e150 bounds
        for name, value in data.items():
            if isinstance(value, bytes) and value:
                data[name] = np.full(len(value) // 8, huge).tobytes()
            elif name in ("r_k", "r_alpha", "magnitude_sum"):
                data[name] = huge
        data["tick"] = FAR_TICK  # also past the run's last, whichever check comes first
        return key, self._pack(data)

    def not_finite(self) -> tuple[str, bytes]:
        key, data = self._wire()
        bad = self.rng.choice([float("nan"), float("inf"), -float("inf")])
        data["t"] = bad
        return key, self._pack(data)

    def wrong_sender(self) -> tuple[str, bytes]:
        key, data = self._wire()
        data["sender"] = self.rng.choice(["agent/0", "agent/1", "world", "intruder", "recorder"])
        if self.keys.owner_of(key) == data["sender"]:
            data["sender"] = "intruder"
        return key, self._pack(data)

    def valid_but_far_ahead(self) -> tuple[str, bytes]:
        target = self._target()  # every sample carries FAR_TICK
        return target.key, self._pack(to_wire(target.sample))

    def unknown_key(self) -> tuple[str, bytes]:
        junk = f"{self.rng.randrange(10**9)}"
        key = self.rng.choice([f"{self.keys.prefix}/fuzz/{junk}",
                               f"{self.keys.prefix}/agent/{junk}/bogus"])  # fmt: skip
        return key, self._pack({"ver": 2})

    def oversized(self) -> tuple[str, bytes]:
        size = self.rng.randrange(self.limit + 1, 4 * self.limit)
        return self._target().key, b"\x00" * size

    def message(self) -> tuple[str, bytes]:
        if self.rng.random() < 0.002:
            return self.oversized()
        return self.rng.choice(self.cases)()


def run_fuzz(rt: Runtime, count: int, seed: int) -> dict[str, Any]:
    body = rt.query(rt.keys.config(), {}, 10.0)
    if not isinstance(body, dict):
        raise UserError(f"run {rt.keys.run}: no world answered on {rt.keys.config()}")
    try:
        config = RunConfig.from_body(body)
    except RunConfigError as exc:
        raise UserError(str(exc)) from None
    scenario = config.scenario
    fuzzer = Fuzzer(rt.keys, scenario.n_robots, len(scenario.obstacles), seed)
    sent: Counter[str] = Counter()
    for _ in range(count):
        key, payload = fuzzer.message()
        # BLOCK: never dropped on the way (Zenoh's default reliability is reliable)
        rt.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
        sent[key] += 1
    # One round trip through the router to the world: every put above is forwarded before.
    rt.query(rt.keys.config(), {}, 10.0)
    return {"run": rt.keys.run, "seed": seed, "total": count, "sent": dict(sorted(sent.items()))}


def main(args: argparse.Namespace) -> int:
    if args.count < 0:
        raise UserError("--count must be >= 0")
    env = environment()
    net = endpoints_from_args(args, env)
    keys = run_from_args(args, env)
    with Runtime(net, keys, "fuzz") as rt:
        report = run_fuzz(rt, args.count, args.seed)
    if args.quiet:
        return EXIT_OK
    print(json.dumps(report), flush=True)
    print(f"swarm fuzz: sent {args.count} messages to run {keys.run}", file=sys.stderr)
    if args.verbose:
        for key, n in report["sent"].items():
            print(f"swarm fuzz: {n:>8} on {key}", file=sys.stderr)
    return EXIT_OK
