"""TetraWinding-v0 stays the paper's reproduction: the cases of scripts/kpi_digest.py against their pinned digests.

A digest is bit-identical for one numeric environment (CPU, libraries), not across them: the same code gives
other last bits on another machine. Two are pinned:

* the machines up to 2026-12-16: the digests ``python scripts/kpi_digest.py --json`` printed before
  TetraWinding-v1 existed (total ``27e6b519...f233``, unchanged since issue 9);
* the machine of 2026-12-20 (an AMD EPYC without AVX-512; numpy 2.4.6, casadi 3.8.2, pin 4.1.0,
  pybullet 3.2.7): total ``aedf57ff...591a``. There the code of before this session (commit 40da5d8) and the
  code after it print the same five digests; which part of the environment moves the bits was not found
  (with numpy 2.4.5, casadi 3.8.1, pin 4.0.0, scipy 1.17.0, gymnasium 1.3.0, ``OPENBLAS_CORETYPE=Prescott``
  or numpy without AVX2 the short case prints this machine's digest too).

A change that moves a single bit of v0's KPIs or trajectories matches neither and fails here. The short case
runs in every suite; the four default-task cases (the full plan, about 3 minutes cold) with ``-m slow``.
"""

import hashlib
import json

import pytest
from script_loader import load_script

#: The pinned digests of each numeric environment, and their total (what ``kpi_digest.py`` prints).
PINNED_BY_ENVIRONMENT = {
    "up to 2026-12-16": ({
        "default identity": "41632dce5ecca17150304abfc597b68c54df425e492bf07adad868094081c254",
        "default good": "e34d70a8b02a31305d2a7e253730db83c342e9b0c4a29b2c1eaea510f3d65c65",
        "default aggressive-stable": "c49783c88f7aaf5e4ed8d8e5c10ab6f3bbf5c54ac056aaff77b7ae8eb17555ae",
        "default chaotic": "0514347a424fa8537b768fde1bb5f58e7bd51408a20f68bf07a952c50e6c5a6e",
        "short noisy": "05d4b282be4e60cf64940c3735165688864fdbc6303f79d48a0777ec8ae26f3c",
    }, "27e6b519370b68495597cd9c746d1e42f93697e147b16f2d187a25e39088f233"),
    "2026-12-20, AMD EPYC without AVX-512": ({
        "default identity": "72cf776cee76f4965c351b4bd7ede1d1c6c655818e1926dc9069a08d6bd395c8",
        "default good": "3c129098019017c7b98316307ca8c837930b675332b0a0cf3ec6a8ce45f27037",
        "default aggressive-stable": "5bc1b02bef6d94222e76c5801d9568e328d27c75fa6c6499bf1114cea47d9d3a",
        "default chaotic": "e110652ab919a6d4d5633da9f1ea7bea4a65b1305bcaf01aa923796d6431f77f",
        "short noisy": "8a8069727d59986f586c35483997f3a5feda83b19b42907bd636e7a55bec2fad",
    }, "aedf57ff17e0b1c74f7233510cbc4fedba2dd6081a026da7f363d8339b70591a"),
}
CASES = list(next(iter(PINNED_BY_ENVIRONMENT.values()))[0])


def _case_digest(label: str) -> str:
    digest = load_script("kpi_digest")
    (kwargs, seed, q, r), = [(k, s, q, r) for name, k, s, q, r in digest.CASES if name == label]
    kpi, blob = digest.run_case(kwargs, seed, q, r)
    return hashlib.sha256(blob + json.dumps(kpi, sort_keys=True).encode()).hexdigest()


def _known(label: str) -> set[str]:
    return {pins[label] for pins, _ in PINNED_BY_ENVIRONMENT.values()}


def test_the_pins_are_the_scripts_cases_and_total():
    digest = load_script("kpi_digest")
    for pins, total in PINNED_BY_ENVIRONMENT.values():
        assert [c[0] for c in digest.CASES] == list(pins)
        h = hashlib.sha256()
        for value in pins.values():
            h.update(value.encode())
        assert h.hexdigest() == total


def test_the_short_case_is_bit_identical():
    assert _case_digest("short noisy") in _known("short noisy")


@pytest.mark.slow
@pytest.mark.parametrize("label", [k for k in CASES if k.startswith("default")])
def test_the_default_task_cases_are_bit_identical(label):
    assert _case_digest(label) in _known(label)
