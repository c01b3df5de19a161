"""TetraWinding-v0 stays the paper's reproduction: the cases of scripts/kpi_digest.py against their pinned digests.

The digests were printed by ``python scripts/kpi_digest.py --json`` before TetraWinding-v1 existed
(total ``27e6b519...f233``, unchanged since issue 9). A change that moves a single bit of v0's KPIs
or trajectories fails here. The short case runs in every suite; the four default-task cases (the
full plan, about 3 minutes cold) with ``-m slow``.
"""

import hashlib
import json

import pytest
from script_loader import load_script

PINNED = {
    "default identity": "41632dce5ecca17150304abfc597b68c54df425e492bf07adad868094081c254",
    "default good": "e34d70a8b02a31305d2a7e253730db83c342e9b0c4a29b2c1eaea510f3d65c65",
    "default aggressive-stable": "c49783c88f7aaf5e4ed8d8e5c10ab6f3bbf5c54ac056aaff77b7ae8eb17555ae",
    "default chaotic": "0514347a424fa8537b768fde1bb5f58e7bd51408a20f68bf07a952c50e6c5a6e",
    "short noisy": "05d4b282be4e60cf64940c3735165688864fdbc6303f79d48a0777ec8ae26f3c",
}
TOTAL = "27e6b519370b68495597cd9c746d1e42f93697e147b16f2d187a25e39088f233"


def _case_digest(label: str) -> str:
    digest = load_script("kpi_digest")
    (kwargs, seed, q, r), = [(k, s, q, r) for name, k, s, q, r in digest.CASES if name == label]
    kpi, blob = digest.run_case(kwargs, seed, q, r)
    return hashlib.sha256(blob + json.dumps(kpi, sort_keys=True).encode()).hexdigest()


def test_the_pins_are_the_scripts_cases_and_total():
    digest = load_script("kpi_digest")
    assert [c[0] for c in digest.CASES] == list(PINNED)
    total = hashlib.sha256()
    for value in PINNED.values():
        total.update(value.encode())
    assert total.hexdigest() == TOTAL


def test_the_short_case_is_bit_identical():
    assert _case_digest("short noisy") == PINNED["short noisy"]


@pytest.mark.slow
@pytest.mark.parametrize("label", [k for k in PINNED if k.startswith("default")])
def test_the_default_task_cases_are_bit_identical(label):
    assert _case_digest(label) == PINNED[label]
