"""What a saved policy was trained for, and the check that it fits the env it is to be applied on.

A model saved by :meth:`agents.rl.RLTuner.save` carries in its metadata (:data:`agents.rl.METADATA_KEY`)
the record of its training env (:func:`env_record`):

* ``env_id``: the registered env (``TetraWinding-v0`` or ``-v1``);
* ``task``: the base product (core edge, core centre, TCP speed) and the layers and edges of its
  task (resolved: ``gym.make(id)`` and ``gym.make(id, layers=4)`` are one task);
* ``observation`` and ``action``: the lengths of the policy's observation and action;
* ``held_pose``: with ``param="tied"`` on v1, the pose weights the policy's actions hold (what a
  tied action means depends on them: those of :attr:`RLConfig.initial_weights`, else the env's
  initial pose); None otherwise;
* ``scenario`` and ``scenario_definition``: the scenario it was trained on, by name and as it was
  defined then (``Scenario.to_dict``; reported, not checked: a policy may be applied under any
  scenario, and the benchmark says when a preset's definition has changed since the training).

:func:`fit_problems` compares a record with the record an env (or a run's configuration) expects;
:meth:`~agents.rl.RLTuner.setup` and the benchmark refuse a model that differs in any checked key.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym

from agents.space import action_map_of, initial_weights_of

#: The keys of a record that must be equal for a model to be applied on an env.
CHECKED = ("env_id", "task", "observation", "action", "held_pose")


def task_record(env: gym.Env[Any, Any]) -> dict[str, Any] | None:
    """``{"edge_length", "core_center", "tcp_speed", "layers", "edges"}`` of an env's base product and task,
    None if the env cannot say."""
    config = getattr(env.unwrapped, "config", None)
    task = getattr(config, "task", None)
    product = getattr(config, "product", None)
    if task is None or product is None:
        return None
    return {"edge_length": float(product.edge_length), "core_center": [float(c) for c in product.core_center],
            "tcp_speed": float(product.tcp_speed), "layers": int(task.layers),
            "edges": None if task.edges is None else int(task.edges)}


def held_pose(env: gym.Env[Any, Any], param: str, initial: Mapping[str, Any] | None = None) -> list[float] | None:
    """The pose weights a ``param`` policy holds on ``env``: ``initial["pose"]`` if given, else the env's initial
    pose; None for ``diag`` (which tunes them) or an env without pose weights (v0)."""
    if param == "diag" or not action_map_of(env).pose:
        return None
    if initial is not None and "pose" in initial:
        return [float(w) for w in initial["pose"]]
    weights = initial_weights_of(env)
    return [float(w) for w in weights["pose"]] if weights and "pose" in weights else None


def session_spaces(env: gym.Env[Any, Any], param: str, initial: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The policy's spaces on ``env`` for ``param``: ``{"observation", "action", "held_pose"}`` (``initial``: the
    sessions' first weights, :attr:`RLConfig.initial_weights`)."""
    n_a = action_map_of(env).n if param == "diag" else 2
    shape = getattr(env.observation_space, "shape", None)
    n_e = int(shape[0]) if shape else 4
    return {"observation": n_e + n_a, "action": n_a, "held_pose": held_pose(env, param, initial)}


def env_record(env: gym.Env[Any, Any], param: str, initial: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The record of ``env`` (module docstring; the scenario is its configured one, None if unknown)."""
    spec = getattr(env, "spec", None)
    config = getattr(env.unwrapped, "config", None)
    scenario = getattr(config, "scenario", None)
    to_dict = getattr(scenario, "to_dict", None)
    definition = to_dict() if callable(to_dict) else None
    return {"env_id": getattr(spec, "id", None), "task": task_record(env), **session_spaces(env, param, initial),
            "scenario": getattr(scenario, "name", None), "scenario_definition": definition}


def _text(key: str, value: Any) -> str:
    if key == "task" and isinstance(value, Mapping):
        edges = "all edges" if value.get("edges") is None else f"{value['edges']} edges"
        return (f"{value.get('layers')} layer(s), {edges}, core edge {value.get('edge_length')} m at "
                f"{value.get('core_center')}, {value.get('tcp_speed')} m/s")
    return repr(value)


def fit_problems(record: Mapping[str, Any] | None, expected: Mapping[str, Any]) -> list[str]:
    """What keeps a model with ``record`` from the env of ``expected`` (empty: it fits).

    Only the keys of :data:`CHECKED` that ``expected`` holds with a value (not None) are compared; a
    model saved without a record fits nothing.
    """
    if record is None:
        return ["the model has no record of the env it was trained on (saved by an older version): train it again"]
    out = []
    for key in CHECKED:
        want = expected.get(key)
        if key not in expected or (want is None and key != "held_pose"):
            continue
        got = record.get(key)
        if _canonical(got) != _canonical(want):
            what = {"env_id": "env", "task": "task", "observation": "observation length", "action": "action length",
                    "held_pose": "held pose weights"}[key]
            out.append(f"{what}: trained on {_text(key, got)}, here {_text(key, want)}")
    return out


def _canonical(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _canonical(v) for k, v in sorted(value.items())}
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def check_fits(record: Mapping[str, Any] | None, expected: Mapping[str, Any], where: str) -> None:
    """Raise ``ValueError`` naming every :func:`fit_problems` of the model at ``where``."""
    problems = fit_problems(record, expected)
    if problems:
        raise ValueError(f"the policy {where} does not fit this env: " + "; ".join(problems)
                         + " (train one for it, e.g. scripts/benchmark.py --tuners rl)")
