"""The physics steps of one control period of the plant, compiled: the servo law and the simulator calls in C.

:meth:`winding_env.plant.PybulletPlant.step` runs :attr:`~winding_env.plant.PlantConfig.substeps` physics
steps per control period; in each, the servo law of :mod:`winding_env.plant` (gravity feed-forward, PI, clip,
anti-windup, viscous friction) and four simulator calls. In Python that loop costs more than the simulator
calls themselves. ``servo_step.c`` (beside this file) is the same loop as a CPython extension: it makes the
same calls (pinocchio's ``computeGeneralizedGravity``, PyBullet's ``setJointMotorControlArray``,
``applyExternalForce``, ``stepSimulation``, ``getJointStates``) with the same arguments in the same order,
and evaluates the servo law with the same double operations in the same order. Built with
``-ffp-contract=off`` (no fused multiply-add) and without ``-ffast-math``, its results are IEEE-identical to
the Python loop's: the KPIs keep their bits (``tests/test_servo_step.py`` checks both loops against each
other, ``tests/test_digest.py`` the KPIs).

PyBullet's four calls a physics step go through PyBullet's C API where it can be attached (:func:`attach`): the b3
functions its shared object exports, on the client handle of the plant's own connection, found through the
object's symbol table (:mod:`winding_env.servo.elf`). They submit the commands PyBullet's Python functions build,
with the same values, without those functions' argument parsing and result tuples. PyBullet's own calls of a
control step (8 physics steps) take 0.10-0.12 ms here this way, against 0.13-0.14 ms through its Python
functions (the floors ``python scripts/solver_bench.py --against`` prints for this checkout and one without it:
docs/results/performance.md). Where the handle cannot be found (a stripped or different shared object) or the
states it reads differ from ``getJointStates``', one warning is logged and the calls go through PyBullet's
Python functions (same results, slower).

The extension also holds the rollout's compiled loop (``repetition``; :mod:`winding_env.rollout`): a repetition's
control steps, each the controller's ``solve``, the physics steps and the TCP, without the Python between them.

The extension is built on first use with the C compiler against the running interpreter's headers and cached
like the NMPC's compiled functions (:func:`winding_env.nmpc.codegen.compiled_library`: keyed by the source,
the interpreter and the compiler command; locked; written atomically; pruned). Without a compiler or the
interpreter's headers, or if the build fails, :func:`compiled_substeps` returns None with one warning per
process and the plant runs its Python loop (same results, slower).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import pybullet as pb

from winding_env.nmpc.codegen import compiled_extension
from winding_env.servo.elf import ElfError, symbol_values

logger = logging.getLogger(__name__)

#: The C source of the extension (package data).
SOURCE = Path(__file__).with_name("servo_step.c")
#: The extension's module name (its ``PyInit_`` symbol) and the stem of its cached artefact.
MODULE = "servo_step"

__all__ = ["MODULE", "SOURCE", "Substeps", "attach", "compiled_substeps"]

#: The compiled loop: ``substeps(plant, u, kp, ki, viscous, force_args, q, qd, integral, out) -> (saturated, tame)``,
#: with ``plant`` what stays fixed while the plant's physics server lives and ``out`` (4 x 6) receiving q, qd,
#: tau and the servo's integral after the control period (see ``servo_step.c``).
Substeps = Callable[..., tuple[bool, bool]]


@functools.lru_cache(maxsize=1)
def compiled_substeps() -> Substeps | None:
    """The compiled loop, built or loaded once per process; None (one warning) where it cannot be built."""
    module = compiled_extension(SOURCE, MODULE, "the plant's physics steps")
    return None if module is None else module.substeps  # type: ignore[no-any-return]


#: The symbols of PyBullet's shared object that locate its client handles: an exported function, and the
#: table of handles by client id in ``pybullet.c`` (not exported).
_ANCHOR, _CLIENTS = "b3ConnectPhysicsDirect", "sPhysicsClients1"


@functools.lru_cache(maxsize=1)
def _bound(substeps: Substeps) -> bool:
    """Bind the extension of ``substeps`` to PyBullet's C API once per process; False (one warning) if it cannot."""
    library = pb.__file__
    try:
        found = symbol_values(library, (_ANCHOR, _CLIENTS)) if library else {}
    except (OSError, ElfError) as exc:
        found, reason = {}, str(exc)
    else:
        reason = f"{library} has no symbol table with {_ANCHOR} and {_CLIENTS}"
    if _ANCHOR in found and _CLIENTS in found:
        try:
            substeps.__self__.bind(library, found[_ANCHOR][0], *found[_CLIENTS], pb.error)  # type: ignore[attr-defined]
            return True
        except RuntimeError as exc:
            reason = str(exc)
    logger.warning("PyBullet's C API cannot be attached (%s): the physics steps call PyBullet's Python functions "
                   "(same results, slower)", reason)
    return False


def attach(substeps: Substeps, client: int, body: int, joints: Sequence[int]) -> object | None:
    """The C API's handle of a plant's PyBullet client, body and joints for ``substeps``; None to call Python.

    ``substeps`` is :func:`compiled_substeps`' function (its extension module holds the C API). The handle is
    used only if the joint states it reads equal ``getJointStates``' to the bit; otherwise, as where the C API
    cannot be bound, the physics steps call PyBullet's Python functions (one warning each way).
    """
    if not _bound(substeps):
        return None
    dofs = [pb.getJointInfo(body, j, physicsClientId=client)[4] for j in joints]  # uIndex: the velocity index
    try:
        api, q, qd = substeps.__self__.attach(client, body, list(joints), dofs, pb.TORQUE_CONTROL)  # type: ignore[attr-defined]
    except (RuntimeError, pb.error) as exc:
        logger.warning("PyBullet's C API cannot be attached to client %d (%s): the physics steps call PyBullet's "
                       "Python functions (same results, slower)", client, exc)
        return None
    states = pb.getJointStates(body, list(joints), physicsClientId=client)
    if [s[0] for s in states] != q or [s[1] for s in states] != qd:
        _warn_mismatch()
        return None
    return api  # type: ignore[no-any-return]


@functools.lru_cache(maxsize=1)
def _warn_mismatch() -> None:
    logger.warning("PyBullet's C API reads other joint states than getJointStates: the physics steps call PyBullet's "
                   "Python functions (same results, slower)")
