"""The parts of one closed-loop repetition on the shortest task (one edge of one layer), and the check that two
repetition logs are bit-identical, shared by the tests of the rollout loop."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any

import numpy as np

from winding_env.nmpc import ControllerConfig, TrackingNMPC
from winding_env.plant import PlantConfig, PybulletPlant
from winding_env.reference import TaskConfig, build_reference

#: One edge of one layer.
SHORT = {"layers": 1, "edges": 1}


def short_loop_parts() -> Iterator[tuple[Any, TrackingNMPC, PybulletPlant]]:
    """(reference, controller, plant) of the short task; the plant is closed when the generator is."""
    task = TaskConfig(**SHORT)
    plant = PybulletPlant(PlantConfig(), np.array(task.tcp_offset))
    try:
        yield build_reference(task), TrackingNMPC(ControllerConfig(tcp_offset=task.tcp_offset)), plant
    finally:
        plant.close()


def logs_equal(a: Any, b: Any) -> None:
    """Every field of two repetition logs bit-identical, but the wall-clock solve times."""
    for f in dataclasses.fields(a):
        if f.name != "solve_time_s":  # the only wall-clock field
            np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)
