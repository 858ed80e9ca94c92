"""The reference's whole runs of every built-in scenario, bit for bit as before the layering.

The digests in tests/golden/reference-digests.json were made by the reference of the commit
before swarm/ was split into its layers (7171b91). A change that moves code must leave them
as they are; a change that means to alter the model must say so and make them again.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from swarm.config.scenario import load_scenario
from swarm.sim.reference import simulate

GOLDEN = json.loads((Path(__file__).parents[1] / "golden/reference-digests.json").read_text())


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_the_reference_run_is_bit_identical_to_the_recorded_digest(name: str) -> None:
    digests = {key: hashlib.sha256() for key in ("p", "v", "u", "r_k")}
    for record in simulate(load_scenario(name).scenario):
        digests["p"].update(record.obs.p.tobytes())
        digests["v"].update(record.obs.v.tobytes())
        digests["u"].update(np.ascontiguousarray(record.u).tobytes())
        digests["r_k"].update(np.float64(record.adaptation.r_k).tobytes())
    assert {key: h.hexdigest() for key, h in digests.items()} == GOLDEN[name]
