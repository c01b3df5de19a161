"""Clearance truth from the physics engine: robot, nozzle and core as PyBullet collision bodies.

Public entry points::

    from winding_env.clearance import ClearanceScene

    scene = ClearanceScene(Nozzle(), tcp_offset=(0.0, 0.0, 0.1))
    report = scene.check(q, core.vertices)      # q: (K, 6) joint path, e.g. info["trajectory"]["q"]
    report.core, report.self_clearance, report.first_collision

Modules: :mod:`.shapes` (the cylinders of the robot and the nozzle, their poses along a path,
the bounds that prune queries), :mod:`.search` (exact minima under a lower bound),
:mod:`.scene` (the PyBullet client and the report), :mod:`.timing` (the two ways of computing
clearances measured against each other).
"""

from __future__ import annotations

from winding_env.clearance.scene import SKIPPED_PAIRS, ClearanceReport, ClearanceScene, Collision

__all__ = ["SKIPPED_PAIRS", "ClearanceReport", "ClearanceScene", "Collision"]
