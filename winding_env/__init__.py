"""TetraWinding: learn the weights of a nonlinear MPC across repetitions of a winding task.

Importing the package registers the Gymnasium id ``TetraWinding-v0``; one ``step`` of that
environment is one full closed-loop repetition of carbon-fibre winding on a tetrahedral core.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

_ENV_IDS = {"TetraWinding-v0": "winding_env.envs.tetra_winding:TetraWindingEnv"}

for _env_id, _entry_point in _ENV_IDS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point=_entry_point)

__all__ = ["__version__"]
