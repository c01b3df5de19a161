"""The physics steps of one control period of the plant, compiled: the servo law and the simulator calls in C.

:meth:`winding_env.plant.PybulletPlant.step` runs :attr:`~winding_env.plant.PlantConfig.substeps` physics
steps per control period; in each, the servo law of :mod:`winding_env.plant` (gravity feed-forward, PI, clip,
anti-windup, viscous friction) and four simulator calls. In Python that loop costs more than the simulator
calls themselves. ``servo_step.c`` (beside this file) is the same loop as a CPython extension: it calls the
same Python objects (pinocchio's ``computeGeneralizedGravity``, PyBullet's ``setJointMotorControlArray``,
``applyExternalForce``, ``stepSimulation``, ``getJointStates``) with the same arguments in the same order,
and evaluates the servo law with the same double operations in the same order. Built with
``-ffp-contract=off`` (no fused multiply-add) and without ``-ffast-math``, its results are IEEE-identical to
the Python loop's: the KPIs keep their bits (``tests/test_servo_step.py`` checks both loops against each
other, ``tests/test_digest.py`` the KPIs).

The extension is built on first use with the C compiler against the running interpreter's headers and cached
like the NMPC's compiled functions (:func:`winding_env.nmpc.codegen.compiled_library`: keyed by the source,
the interpreter and the compiler command; locked; written atomically; pruned). Without a compiler or the
interpreter's headers, or if the build fails, :func:`compiled_substeps` returns None with one warning per
process and the plant runs its Python loop (same results, slower).
"""

from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
import logging
import shutil
import subprocess
import sys
import sysconfig
from collections.abc import Callable
from pathlib import Path
from typing import Any

from winding_env.nmpc.codegen import compiled_library, source_fingerprint

logger = logging.getLogger(__name__)

#: The C source of the extension (package data).
SOURCE = Path(__file__).with_name("servo_step.c")
#: The extension's module name (its ``PyInit_`` symbol) and the stem of its cached artefact.
MODULE = "servo_step"
#: Compiler flags that keep the arithmetic IEEE-identical to Python's floats (after the cache's ``-O2``).
EXACT_FLAGS: tuple[str, ...] = ("-ffp-contract=off", "-fno-fast-math")

#: The compiled loop: ``substeps(plant, u, kp, ki, viscous, force_args, q, qd, integral, out) -> saturated``,
#: with ``plant`` what stays fixed while the plant's physics server lives and ``out`` (4 x 6) receiving q, qd,
#: tau and the servo's integral after the control period (see ``servo_step.c``).
Substeps = Callable[..., bool]


def _load(path: str) -> Substeps:
    loader = importlib.machinery.ExtensionFileLoader(MODULE, path)
    spec = importlib.util.spec_from_file_location(MODULE, path, loader=loader)
    if spec is None:
        raise RuntimeError(f"cannot load the extension {path}")
    try:
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
    except ImportError as exc:
        raise RuntimeError(str(exc)) from exc
    fn: Substeps = module.substeps
    return fn


def _generate(work: Path) -> Path:
    target = work / SOURCE.name
    shutil.copyfile(SOURCE, target)
    return target


@functools.lru_cache(maxsize=1)
def compiled_substeps() -> Substeps | None:
    """The compiled loop, built or loaded once per process; None (one warning) where it cannot be built."""
    include = sysconfig.get_paths().get("include")
    if not include or not (Path(include) / "Python.h").is_file():
        logger.warning("the Python headers (Python.h) are not installed: the plant's physics steps run in Python "
                       "(same results, slower)")
        return None
    fingerprint = source_fingerprint(SOURCE.read_bytes(), sys.version, str(sysconfig.get_config_var("EXT_SUFFIX")),
                                     include)
    try:
        fn: Any = compiled_library(_generate, _load, MODULE, fingerprint, flags=(*EXACT_FLAGS, f"-I{include}"))
    except (OSError, subprocess.CalledProcessError, RuntimeError) as exc:
        detail = getattr(exc, "stderr", None) or exc
        logger.warning("could not build the compiled physics steps (%s): they run in Python (same results, slower)",
                       str(detail).strip()[:500])
        return None
    if fn is None:  # no compiler: compiled_library warned
        return None
    return fn  # type: ignore[no-any-return]
