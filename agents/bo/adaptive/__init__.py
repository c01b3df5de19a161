"""Adaptive Bayesian optimisation of the NMPC weights on BoTorch, warm-started from offline data.

Three tuners, each a :class:`agents.base.Tuner` (:mod:`agents.bo.adaptive.tuners`):

* :class:`TVBOTuner` (``bo-tv``): TV-GP-UCB, a kernel that forgets (Bogunovic et al., 2016);
* :class:`ETBOTuner` (``bo-et``): ET-GP-UCB, an event-triggered reset of the data (Brunzema et al.,
  TMLR 2025);
* :class:`SafeBOTuner` (``bo-safe``): one GP per KPI error, only weights predicted in spec (SafeOpt logic).

Their hyper-parameters (:mod:`agents.bo.adaptive.config`) are to be set on training seeds (>= 1000) only.
The GP (:mod:`agents.bo.adaptive.gp`) refits its hyper-parameters every few evaluations and is conditioned
on new data in between; :mod:`agents.readings.bo_overhead` times a tuner's ask and tell on synthetic data.
Needs BoTorch and torch (the ``safebo`` extra), imported when a tuner is set up.
"""

from agents.bo.adaptive.config import ETConfig, GPConfig, SafeConfig, TVConfig
from agents.bo.adaptive.tuners import AdaptiveBOTuner, ETBOTuner, SafeBOTuner, TVBOTuner, signed_log

__all__ = ["AdaptiveBOTuner", "ETBOTuner", "ETConfig", "GPConfig", "SafeBOTuner", "SafeConfig", "TVBOTuner",
           "TVConfig", "signed_log"]
