"""Bayesian optimisation of the NMPC weights, one family.

* :mod:`.skopt`: :class:`BOTuner`, the paper's Controller 1 on scikit-optimize (set up like MATLAB's
  ``bayesopt``);
* :mod:`.adaptive`: the adaptive tuners on BoTorch for a changing plant (``bo-safe``, ``bo-et``, ``bo-tv``),
  warm-started from offline data; they need the ``safebo`` extra and are imported from there.
"""

from agents.bo.skopt import BOConfig, BOTuner

__all__ = ["BOConfig", "BOTuner"]
