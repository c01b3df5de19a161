"""Bayesian optimisation of the NMPC weights, set up like MATLAB's ``bayesopt`` (the paper's Controller 1).

* **Search space**: the normalised log-weights of the env's action box, ``[-1, 1]`` per
  dimension. ``param="diag"``: every element of the action (9 on ``TetraWinding-v0``, 11 on v1,
  whose last two are the pose weights); ``param="tied"``: 2 (one action shared by all of
  ``diag Q``, one by all of ``diag R``; on v1 the pose weights are held at the env's initial pose).
* **Objective**: the env's scalar cost ``sum_i w_i e_i^2 = -reward`` of each repetition. The GP
  models ``log1p(cost)`` by default (``transform="log1p"``): the cost spans four decades between
  the identity weights (~5e3 on the default task), the optimum (~2) and the unstable corner, and
  a stationary GP fitted to the raw cost is dominated by the cliff. The transform is monotone,
  so it changes neither the ranking of points nor the reported cost (``transform="none"`` fits
  the raw cost, as bayesopt does).
* **Surrogate**: scikit-optimize's ``GaussianProcessRegressor`` with kernel
  ``ConstantKernel * Matern(length_scale=ones(d), nu=2.5)`` (ARD Matern 5/2, one length scale per
  dimension, as bayesopt's default ``ardmatern52``) plus a ``WhiteKernel`` noise term
  (``noise="gaussian"``); the hyper-parameters maximise the log marginal likelihood (with
  ``gp_restarts`` random restarts), ``normalize_y=True``. The simulation is deterministic; the
  fitted noise term (bounded below by sklearn's default) only regularises the fit across the
  non-smooth stability cliff, as bayesopt's fitted ``Sigma`` does.
* **Seed points**: the first evaluation is the env's initial repetition (identity weights);
  then ``n_initial_points`` random points (bayesopt's ``NumSeedPoints`` is 4), all told to the GP.
* **Acquisition**: expected improvement with exploration ``xi`` (skopt's ``EI``, maximised by
  L-BFGS from random starts). MATLAB's ``expected-improvement-plus`` is approximated by its
  overexploitation rule: a proposal ``x`` is *overexploiting* when the posterior standard
  deviation there is below ``exploration_ratio * sigma`` (bayesopt: ``ExplorationRatio = 0.5``
  times the fitted noise standard deviation; ``sigma`` here is that noise std, floored at
  ``sigma_floor`` times the std of the observed objective because our fitted noise is tiny).
  bayesopt then refits with a kernel that inflates the variance between observations; here EI is
  maximised again over ``n_candidates`` random points with ``xi`` multiplied by 10, up to 5
  times, and if every retry still overexploits the candidate with the largest posterior std is
  taken. Each retry is logged; the count is in the result's summary.

* **Batches** (``batch_size = k > 1``, run with an evaluator: ``scripts/tune.py --agent bo
  --batch-size k --executor process``): each round asks scikit-optimize for ``k`` points at once
  with its constant-liar strategy (``Optimizer.ask(n_points=k, strategy="cl_min")``: each point
  is proposed as if the ones before it had returned the lowest cost seen so far), runs them as
  independent repetitions on the executor's workers and tells all ``k`` back. The
  overexploitation retry applies to single asks only.

Requires scikit-optimize (``pip install scikit-optimize``, the ``bo`` extra); imported lazily.
"""

from __future__ import annotations

import logging
import math
import numbers
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from agents.base import Tuner
from agents.optional import require
from winding_env.envs import weights as wmap

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)


def _require_skopt() -> Any:
    return require("skopt", "the BO tuner needs scikit-optimize: pip install scikit-optimize "
                            "(or the 'bo' extra: pip install -e '.[bo]')")


#: skopt's generators of the initial points, and its acquisition optimisers.
POINT_GENERATORS: tuple[str, ...] = ("random", "sobol", "halton", "hammersly", "lhs", "grid")
ACQ_OPTIMIZERS: tuple[str, ...] = ("auto", "lbfgs", "sampling")


@dataclass(frozen=True)
class BOConfig:
    """Hyper-parameters of :class:`BOTuner`.

    Attributes:
        param: ``"diag"`` (one dim per action element: 9, or 11 on v1) or ``"tied"`` (2 dims).
        budget: Default number of evaluations (the paper's 100), including the initial repetition.
        n_initial_points: Random seed points after the initial repetition (bayesopt: 4).
        initial_point_generator: skopt generator of the seed points (``"random"``, ``"sobol"``, ...).
        xi: EI exploration parameter (in units of the modelled objective).
        exploration_ratio: Overexploitation threshold (bayesopt's ``ExplorationRatio``).
        sigma_floor: Floor of the noise std of the rule, relative to the std of the observations.
        n_candidates: Random candidates of the overexploitation retries.
        transform: ``"log1p"`` (model ``log(1 + cost)``) or ``"none"``.
        gp_restarts: Restarts of the likelihood maximisation.
        acq_optimizer: skopt's ``acq_optimizer`` (``"lbfgs"`` or ``"sampling"``).
        batch_size: Points proposed per round when run with an evaluator (1: one at a time).
    """

    param: str = "diag"
    budget: int = 100
    n_initial_points: int = 4
    initial_point_generator: str = "random"
    xi: float = 0.01
    exploration_ratio: float = 0.5
    sigma_floor: float = 0.01
    n_candidates: int = 2000
    transform: str = "log1p"
    gp_restarts: int = 2
    acq_optimizer: str = "lbfgs"
    batch_size: int = 1

    def __post_init__(self) -> None:
        """Validate the fields.

        Raises:
            ValueError: Naming the field and its accepted values: ``param`` ``"diag"``/``"tied"``,
                ``transform`` ``"log1p"``/``"none"``, ``initial_point_generator`` one of skopt's
                (:data:`POINT_GENERATORS`), ``acq_optimizer`` one of :data:`ACQ_OPTIMIZERS`;
                integers ``budget`` in [1, 100000], ``n_initial_points`` in [0, 10000],
                ``n_candidates`` in [1, 10^7], ``gp_restarts`` in [0, 1000]; finite non-negative
                ``xi``, ``exploration_ratio``, ``sigma_floor``.
        """
        for name, allowed in (("param", ("diag", "tied")), ("transform", ("log1p", "none")),
                              ("initial_point_generator", POINT_GENERATORS), ("acq_optimizer", ACQ_OPTIMIZERS)):
            if not isinstance(getattr(self, name), str) or getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name, lo, hi in (("budget", 1, 100_000), ("n_initial_points", 0, 10_000), ("n_candidates", 1, 10**7),
                             ("gp_restarts", 0, 1000)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= int(value) <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
        for name in ("xi", "exploration_ratio", "sigma_floor"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite non-negative number, got {value!r}")
        if isinstance(self.batch_size, bool) or not isinstance(self.batch_size, numbers.Integral) \
                or not 1 <= int(self.batch_size) <= 64:
            raise ValueError(f"batch_size must be an integer in [1, 64], got {self.batch_size!r}")


class BOTuner(Tuner):
    """GP Bayesian optimisation over the action box (see the module docstring).

    Args:
        config: Hyper-parameters.
    """

    name = "bo"

    def __init__(self, config: BOConfig | None = None) -> None:
        super().__init__()
        self.config = config or BOConfig()
        self.opt: Any = None
        self._seed: int | None = None
        self.n_overexploit_retries = 0
        self.n_overexploit_fallbacks = 0

    @property
    def dims(self) -> int:
        """Dimension of the search space (``diag``: that of the env of the current run, v0's before any)."""
        return self.action_map.n if self.config.param == "diag" else 2

    def _to_action(self, x: Any) -> FloatArray:
        x = np.asarray(x, dtype=np.float64)
        if self.config.param == "diag":
            return np.clip(x, -1.0, 1.0)
        # 9 elements: on v1 the loop holds the pose weights at the env's initial pose (Tuner.full_action)
        return np.clip(np.concatenate([np.full(wmap.N_Q, x[0]), np.full(wmap.N_R, x[1])]), -1.0, 1.0)

    def _from_action(self, a: FloatArray) -> list[float]:
        a = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
        if self.config.param == "diag":
            return a.tolist()
        return [float(np.mean(a[: wmap.N_Q])), float(np.mean(a[wmap.N_Q : wmap.N_WEIGHTS]))]

    def _y(self, reward: float) -> float:
        cost = max(-float(reward), 0.0)
        return float(np.log1p(cost)) if self.config.transform == "log1p" else cost

    def setup(self, env: gym.Env[Any, Any], seed: int | None) -> None:
        """Build a fresh skopt ``Optimizer`` seeded with ``seed``."""
        skopt = _require_skopt()
        from skopt.learning import GaussianProcessRegressor
        from skopt.learning.gaussian_process.kernels import ConstantKernel, Matern
        from skopt.space import Real

        c = self.config
        kernel = ConstantKernel(1.0, (1e-3, 1e3)) * Matern(
            length_scale=np.ones(self.dims), length_scale_bounds=(1e-2, 1e2), nu=2.5
        )
        gp = GaussianProcessRegressor(
            kernel=kernel, normalize_y=True, noise="gaussian", n_restarts_optimizer=c.gp_restarts,
            random_state=seed,
        )
        self._seed = seed
        self.opt = skopt.Optimizer(
            dimensions=[Real(-1.0, 1.0) for _ in range(self.dims)],
            base_estimator=gp,
            n_initial_points=c.n_initial_points + 1,  # the initial repetition is the first seed point
            initial_point_generator=c.initial_point_generator,
            acq_func="EI",
            acq_func_kwargs={"xi": c.xi},
            acq_optimizer=c.acq_optimizer,
            random_state=seed,
        )
        self._rng = np.random.default_rng(seed)
        self.n_overexploit_retries = 0
        self.n_overexploit_fallbacks = 0

    def _overexploiting(self, model: Any, xt: FloatArray) -> tuple[bool, FloatArray]:
        _, std = model.predict(np.atleast_2d(xt), return_std=True)
        y = np.asarray(self.opt.yi, dtype=float)
        noise_std = float(np.sqrt(max(getattr(model, "noise_", 0.0) or 0.0, 0.0)) * getattr(model, "y_train_std_", 1.0))
        sigma = max(noise_std, self.config.sigma_floor * float(np.std(y)) if y.size > 1 else 0.0)
        return bool(np.all(std < self.config.exploration_ratio * sigma)), np.asarray(std)

    def ask(self) -> FloatArray:
        """The next point: a seed point, or the EI maximiser with the overexploitation rule."""
        from skopt.acquisition import gaussian_ei

        self.purpose = "bo"
        x = self.opt.ask()
        if self.opt.models:
            model = self.opt.models[-1]
            xt = np.asarray(self.opt.space.transform([x]))
            over, _ = self._overexploiting(model, xt)
            xi = self.config.xi
            tries = 0
            while over and tries < 5:
                tries += 1
                xi *= 10.0
                self.n_overexploit_retries += 1
                cand = self.opt.space.rvs(n_samples=self.config.n_candidates, random_state=self._rng.integers(2**31))
                ct = np.asarray(self.opt.space.transform(cand))
                y_opt = float(np.min(self.opt.yi))
                ei = gaussian_ei(ct, model, y_opt=y_opt, xi=xi)
                k = int(np.argmax(ei))
                x, xt = list(cand[k]), ct[k : k + 1]
                over, _ = self._overexploiting(model, xt)
                logger.debug("overexploiting: retry %d with xi=%.3g", tries, xi)
            if over:
                _, std = model.predict(ct, return_std=True)
                k = int(np.argmax(std))
                x = list(cand[k])
                self.n_overexploit_fallbacks += 1
        return self._to_action(x)

    def ask_batch(self) -> list[FloatArray] | None:
        """``batch_size`` points by the constant-liar strategy (None when ``batch_size == 1``)."""
        if self.config.batch_size == 1:
            return None
        self.purpose = "bo"
        points = self.opt.ask(n_points=self.config.batch_size, strategy="cl_min")
        return [self._to_action(x) for x in points]

    def tell(self, action: FloatArray, obs: FloatArray, reward: float, info: dict[str, Any]) -> None:
        """Tell the GP the (transformed) cost of the repetition."""
        self.opt.tell(self._from_action(action), self._y(reward))

    def summary(self) -> dict[str, Any]:
        """Overexploitation counts and the GP's fitted kernel."""
        model = self.opt.models[-1] if self.opt is not None and self.opt.models else None
        return {
            "dims": self.dims,
            "overexploit_retries": self.n_overexploit_retries,
            "overexploit_fallbacks": self.n_overexploit_fallbacks,
            "kernel": None if model is None else str(model.kernel_),
        }
