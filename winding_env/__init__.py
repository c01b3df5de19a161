"""TetraWinding: learn the weights of a nonlinear MPC across repetitions of a winding task.

Importing the package registers the Gymnasium id ``TetraWinding-v0``; one ``step`` of that
environment is one full closed-loop repetition of carbon-fibre winding on a tetrahedral core.

The public names are importable from here: the env (:class:`TetraWindingEnv`) and its
configuration (:class:`EnvConfig`, :class:`KpiTargets`, :class:`WindingTargets`), the weight maps
of its action space (:func:`action_to_weights`, :func:`weights_to_action`, :func:`weight_bounds`)
and the data it is configured with (:class:`Scenario`, :class:`Conditions`, :class:`Product`).
They are imported on first use, so ``import winding_env`` costs no more than registering the id
(the env pulls in PyBullet, CasADi and Pinocchio).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

_ENV_IDS = {"TetraWinding-v0": "winding_env.envs.tetra_winding:TetraWindingEnv"}

for _env_id, _entry_point in _ENV_IDS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point=_entry_point)

#: Public name -> the module that defines it (imported on first use).
EXPORTS: dict[str, str] = {
    "TetraWindingEnv": "winding_env.envs.tetra_winding",
    "EnvConfig": "winding_env.envs.config",
    "KpiTargets": "winding_env.kpi",
    "WindingTargets": "winding_env.kpi",
    "action_to_weights": "winding_env.envs.weights",
    "weights_to_action": "winding_env.envs.weights",
    "weight_bounds": "winding_env.envs.weights",
    "Scenario": "winding_env.scenarios",
    "Conditions": "winding_env.conditions",
    "Product": "winding_env.products",
}

if TYPE_CHECKING:
    from winding_env.conditions import Conditions
    from winding_env.envs.config import EnvConfig
    from winding_env.envs.tetra_winding import TetraWindingEnv
    from winding_env.envs.weights import action_to_weights, weight_bounds, weights_to_action
    from winding_env.kpi import KpiTargets, WindingTargets
    from winding_env.products import Product
    from winding_env.scenarios import Scenario


def __getattr__(name: str) -> Any:
    module = EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # the next access does not come here
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *EXPORTS})


__all__ = [
    "Conditions",
    "EnvConfig",
    "KpiTargets",
    "Product",
    "Scenario",
    "TetraWindingEnv",
    "WindingTargets",
    "__version__",
    "action_to_weights",
    "weight_bounds",
    "weights_to_action",
]
