"""TetraWinding-v0 stays the paper's reproduction: the cases of scripts/kpi_digest.py against their pinned digests.

A digest is bit-identical for one numeric environment (CPU, libraries), not across them: the same code gives
other last bits on another machine. So each pinned set of digests carries the fingerprint of the environment it
was read on (:func:`fingerprint`; None where it was not recorded), and a case is checked in one of three ways:

* its digest is one of the pinned ones: bit-identical, it passes;
* the environment's fingerprint is that of a pinned set, and the digest is not: a change moved v0's bits, it
  fails (the exact check where it matters: on a machine whose digests are known);
* an environment with no pin: every KPI of the case is compared with the committed table
  ``tests/digest_kpis.json`` at :data:`RTOL` (the chaotic case, whose KPIs differ by percents between
  floating-point environments, only has to stay unstable), and the test warns with the digest to pin.

The short case runs in every suite; the four default-task cases with ``-m slow``. Within one machine the
exact checks also hold elsewhere: serial against Dask against resume (tests/test_parallel.py,
tests/test_runs.py) and the timing hook on and off (tests/test_timing_hook.py).
"""

import hashlib
import json
import platform
import warnings
from importlib.metadata import version
from pathlib import Path
from typing import Any

import pytest
from script_loader import load_script

#: Relative tolerance of a KPI on an environment with no pin.
RTOL = 1e-9
#: The case whose closed loop is chaotic: its KPIs are not compared across environments.
CHAOTIC = "default chaotic"
TABLE = json.loads((Path(__file__).with_name("digest_kpis.json")).read_text())["cases"]


def fingerprint() -> dict[str, Any]:
    """What identifies a numeric environment: the CPU (model, the vector extensions numpy may dispatch to) and the
    versions of the libraries that compute v0's KPIs."""
    flags: set[str] = set()
    model = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and model in ("", platform.machine()):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    except OSError:
        pass
    return {"machine": platform.machine(), "cpu": model, "avx2": "avx2" in flags, "avx512f": "avx512f" in flags,
            **{name: version(name) for name in ("numpy", "casadi", "pin", "pybullet")}}


#: The pinned digests of each numeric environment: (fingerprint or None, the digests, their total as
#: ``kpi_digest.py`` prints it).
PINNED_BY_ENVIRONMENT: dict[str, tuple[dict[str, Any] | None, dict[str, str], str]] = {
    "Intel Xeon": (None, {
        "default identity": "41632dce5ecca17150304abfc597b68c54df425e492bf07adad868094081c254",
        "default good": "e34d70a8b02a31305d2a7e253730db83c342e9b0c4a29b2c1eaea510f3d65c65",
        "default aggressive-stable": "c49783c88f7aaf5e4ed8d8e5c10ab6f3bbf5c54ac056aaff77b7ae8eb17555ae",
        "default chaotic": "0514347a424fa8537b768fde1bb5f58e7bd51408a20f68bf07a952c50e6c5a6e",
        "short noisy": "05d4b282be4e60cf64940c3735165688864fdbc6303f79d48a0777ec8ae26f3c",
    }, "27e6b519370b68495597cd9c746d1e42f93697e147b16f2d187a25e39088f233"),
    "AMD EPYC without AVX-512": ({
        "machine": "x86_64", "cpu": "AMD EPYC", "avx2": True, "avx512f": False,
        "numpy": "2.4.6", "casadi": "3.8.2", "pin": "4.1.0", "pybullet": "3.2.7",
    }, {
        "default identity": "72cf776cee76f4965c351b4bd7ede1d1c6c655818e1926dc9069a08d6bd395c8",
        "default good": "3c129098019017c7b98316307ca8c837930b675332b0a0cf3ec6a8ce45f27037",
        "default aggressive-stable": "5bc1b02bef6d94222e76c5801d9568e328d27c75fa6c6499bf1114cea47d9d3a",
        "default chaotic": "e110652ab919a6d4d5633da9f1ea7bea4a65b1305bcaf01aa923796d6431f77f",
        "short noisy": "8a8069727d59986f586c35483997f3a5feda83b19b42907bd636e7a55bec2fad",
    }, "aedf57ff17e0b1c74f7233510cbc4fedba2dd6081a026da7f363d8339b70591a"),
}
CASES = list(next(iter(PINNED_BY_ENVIRONMENT.values()))[1])


def _run(label: str) -> tuple[dict[str, float], str]:
    digest = load_script("kpi_digest")
    (kwargs, seed, q, r), = [(k, s, q, r) for name, k, s, q, r in digest.CASES if name == label]
    kpi, blob = digest.run_case(kwargs, seed, q, r)
    return kpi, hashlib.sha256(blob + json.dumps(kpi, sort_keys=True).encode()).hexdigest()


def kpi_departures(label: str, kpi: dict[str, float], rtol: float = RTOL) -> list[str]:
    """The KPIs of a case that differ from the committed table by more than ``rtol`` (relative)."""
    if label == CHAOTIC:
        unstable = kpi["max_error_mm"] > 5.0
        return [] if unstable else [f"max_error_mm {kpi['max_error_mm']}: the loop is no longer unstable"]
    expected = TABLE[label]
    return [f"{k} {kpi[k]!r} against {expected[k]!r}" for k in expected
            if abs(kpi[k] - expected[k]) > rtol * max(abs(expected[k]), 1e-300)]


def check_case(label: str, kpi: dict[str, float], digest: str, here: dict[str, Any]) -> str:
    """How the case passed ("pinned" or "tolerance"); AssertionError where it fails (see the module docstring)."""
    if digest in {pins[label] for _, pins, _ in PINNED_BY_ENVIRONMENT.values()}:
        return "pinned"
    known = [name for name, (fp, _, _) in PINNED_BY_ENVIRONMENT.items() if fp == here]
    assert not known, f"{label}: digest {digest} differs from the pin of this environment ({known[0]}): " \
                      "a change moved v0's results"
    departures = kpi_departures(label, kpi)
    assert not departures, f"{label}: on an environment with no pin ({here}) the KPIs depart from " \
                           f"tests/digest_kpis.json: {departures}"
    warnings.warn(f"{label}: no digest pinned for this environment {here}; its digest is {digest} "
                  "(pin it in tests/test_digest.py: python scripts/kpi_digest.py --json)", UserWarning, stacklevel=2)
    return "tolerance"


def test_the_pins_are_the_scripts_cases_and_total():
    digest = load_script("kpi_digest")
    assert set(TABLE) == set(CASES)
    for _, pins, total in PINNED_BY_ENVIRONMENT.values():
        assert [c[0] for c in digest.CASES] == list(pins)
        h = hashlib.sha256()
        for value in pins.values():
            h.update(value.encode())
        assert h.hexdigest() == total


def test_the_check_is_exact_on_a_pinned_environment_and_tolerant_elsewhere():
    label, good = "short noisy", dict(TABLE["short noisy"])
    pinned_fp, pins, _ = PINNED_BY_ENVIRONMENT["AMD EPYC without AVX-512"]
    assert pinned_fp is not None
    assert check_case(label, good, pins[label], pinned_fp) == "pinned"
    with pytest.raises(AssertionError, match="a change moved"):
        check_case(label, good, "0" * 64, pinned_fp)
    elsewhere = {**pinned_fp, "cpu": "Some Other CPU"}
    with pytest.warns(UserWarning, match="its digest is " + "0" * 64):
        assert check_case(label, {**good, "rmse_mm": good["rmse_mm"] * (1 + 1e-12)}, "0" * 64, elsewhere) == "tolerance"
    with pytest.raises(AssertionError, match="rmse_mm"):
        check_case(label, {**good, "rmse_mm": good["rmse_mm"] * (1 + 1e-6)}, "0" * 64, elsewhere)
    assert kpi_departures(CHAOTIC, {"max_error_mm": 0.5})  # a chaotic case that became stable is a departure


def test_the_short_case_is_bit_identical():
    kpi, digest = _run("short noisy")
    check_case("short noisy", kpi, digest, fingerprint())


@pytest.mark.slow
@pytest.mark.parametrize("label", [k for k in CASES if k.startswith("default")])
def test_the_default_task_cases_are_bit_identical(label):
    kpi, digest = _run(label)
    check_case(label, kpi, digest, fingerprint())
