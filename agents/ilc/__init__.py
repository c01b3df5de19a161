"""The paper's iterative tuning law (eq:ilc:closedform, Algorithm alg:ilc_nmpc) and its variants, one family.

* :mod:`.config`: :class:`ILCConfig`, the hyper-parameters, and the storage of a sensitivity matrix;
* :mod:`.law`: the update law as pure functions (the norm-optimal step, the secant refresh of ``S``);
* :mod:`.safe`: :class:`SafeLaw`, the do-no-harm monitoring law (``ILCConfig(safe=True)``) the tuner holds;
* :mod:`.sweep` and :mod:`.drift`: the robust law's nominal sweep, and :class:`DriftLaw`, its monitoring on a
  changing plant (``ILCConfig(monitor=True)``, the benchmark's ``ilc-robust``);
* :mod:`.tuner`: :class:`ILCTuner`, which applies the law across repetitions; its docstring says what each
  choice of the config does and why.
"""

from agents.ilc.config import DIFFERENCES, MODES, REFRESH, ILCConfig, load_sensitivity, save_sensitivity
from agents.ilc.law import norm_optimal_update, secant_update
from agents.ilc.tuner import ILCTuner

__all__ = [
    "DIFFERENCES", "MODES", "REFRESH", "ILCConfig", "ILCTuner", "load_sensitivity", "norm_optimal_update",
    "save_sensitivity", "secant_update",
]
