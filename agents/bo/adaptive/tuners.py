"""The adaptive BO tuners: ``bo-tv`` (forgetting kernel), ``bo-et`` (event-triggered reset), ``bo-safe``.

All three work in a :class:`agents.space.WeightSpace` (``tied`` by default, pose weights held on v1;
``ratio`` or ``diag`` by config), scaled to the unit cube, and are warm-started from offline data:

* ``warm["weights"]``: the nominal-best incumbent, run as the episode's first repetition;
* ``warm["evaluations"]``: offline evaluations ``{"weights", "obs", "reward", "targets_met"}`` (the
  nominal-best sweep and offline tied BO on the nominal plant, seeds >= 1000:
  :func:`agents.benchmark.offline.warm_start`), told to the GP at ``t = 0`` before the episode.
  Evaluations whose weights are outside the space (e.g. other pose weights in ``tied``) are projected.

The objective is the worst normalised error ``g(max_i e_i)`` by default (or ``log(1 + cost)``,
``cost = -reward``, as :mod:`agents.bo`: :attr:`GPConfig.objective`). ``bo-tv`` and ``bo-et`` propose the
minimiser of the lower confidence bound ``mu - sqrt(beta) sigma`` over a fixed-size candidate set (within
``trust_radius`` of the data); ``bo-safe`` keeps one GP per error component ``e_i`` (on ``g(e) = sign(e) log(1 + |e|)``,
which keeps the sign: ``g(e) <= 0`` iff ``e <= 0``) besides the cost's, proposes only candidates whose
upper bound ``mu_i + sqrt(safety_beta) sigma_i <= 0`` for every ``i``, the lowest cost bound among
them, and otherwise keeps the incumbent (the lowest-cost weights seen, in the episode first, that met
every target; before any, the warm start's nominal-best weights; without a warm start, the first
repetition's weights).

The hyper-parameters (:mod:`agents.bo.adaptive.config`) are to be set on training seeds (>= 1000) only.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from agents.base import Tuner
from agents.bo.adaptive.config import ETConfig, GPConfig, SafeConfig, TVConfig
from agents.bo.adaptive.gp import Surrogate
from agents.space import WeightSpace, initial_weights_of
from winding_env.envs import weights as wmap

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)


def signed_log(e: Any) -> FloatArray:
    """``sign(e) log(1 + |e|)``: a monotone map of the error vector that keeps ``e <= 0`` as ``g <= 0``."""
    e = np.asarray(e, dtype=np.float64)
    return np.sign(e) * np.log1p(np.abs(e))


def _cost_target(reward: float) -> float:
    return float(np.log1p(max(-float(reward), 0.0)))


def objective_target(objective: str, obs: Any, reward: float) -> float:
    """What the objective's GP models (:attr:`GPConfig.objective`): ``g(max_i e_i)`` or ``log(1 + cost)``."""
    if objective == "worst":
        return float(signed_log(np.max(np.asarray(obs, dtype=np.float64))))
    return _cost_target(reward)


def check_warm(warm: Mapping[str, Any] | None) -> None:
    """Refuse a malformed warm start.

    Raises:
        ValueError: If ``warm`` is not a mapping with ``"weights"`` (``{"Q", "R"[, "pose"]}``) and optional
            ``"evaluations"`` (each with ``"weights"``, ``"obs"``, ``"reward"``, ``"targets_met"``).
    """
    if warm is None:
        return
    if not isinstance(warm, Mapping) or not isinstance(warm.get("weights"), Mapping) \
            or not {"Q", "R"} <= set(warm["weights"]):
        raise ValueError("a warm start is a mapping with 'weights' ({'Q', 'R'[, 'pose']}) and optional "
                         f"'evaluations', got {type(warm).__name__}")
    for ev in warm.get("evaluations") or []:
        if not isinstance(ev, Mapping) or not {"weights", "obs", "reward", "targets_met"} <= set(ev):
            raise ValueError("each warm-start evaluation needs 'weights', 'obs', 'reward' and 'targets_met'")


class AdaptiveBOTuner(Tuner):
    """The shared machinery: the space, warm start, candidates, the incumbent (module docstring).

    Args:
        config: Hyper-parameters (set on training seeds >= 1000 only).
        warm: The warm start (module docstring), or None (then the env's initial weights come first).
    """

    name = "bo-adaptive"
    #: GP outputs beyond the cost (bo-safe: the error components).
    _safe = False

    def __init__(self, config: GPConfig | None = None, warm: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        check_warm(warm)
        self.config: GPConfig = config or GPConfig()
        self.warm = warm
        self.space: WeightSpace | None = None
        self.gp: Surrogate | None = None
        self.t = 0
        self.n_warm = 0
        self._incumbent: tuple[int, float, FloatArray] | None = None  # (online?, cost, u)
        self._warm_u: FloatArray | None = None
        self._rng = np.random.default_rng()
        self._first_u: FloatArray | None = None
        self.setup_time_s = 0.0

    # ------------------------------------------------------------------ space
    def _surrogate(self, n_out: int, eps: float | None = None, floor: FloatArray | None = None) -> Surrogate:
        c = self.config
        assert self.space is not None
        return Surrogate(self.space.dim, n_out, eps=eps, refit_every=c.refit_every, fit_maxiter=c.fit_maxiter,
                         noise_floor=c.noise_floor, lengthscale_bounds=(c.lengthscale_min, c.lengthscale_max),
                         threads=c.torch_threads, pessimistic=c.pessimistic, floor=floor)

    def _make_surrogate(self, n_e: int) -> Surrogate:
        """The GP of the cost (one output)."""
        return self._surrogate(1)

    def _unit(self, theta: FloatArray) -> FloatArray:
        assert self.space is not None
        lo, hi = self.space.bounds()
        return np.clip((np.asarray(theta, dtype=np.float64) - lo) / (hi - lo), 0.0, 1.0)

    def _theta(self, u: FloatArray) -> FloatArray:
        assert self.space is not None
        lo, hi = self.space.bounds()
        return lo + np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0) * (hi - lo)

    def _u_of_weights(self, weights: Mapping[str, Any]) -> FloatArray:
        assert self.space is not None
        lo, hi = wmap.weight_bounds()
        q = np.clip(np.asarray(weights["Q"], dtype=np.float64), lo[: wmap.N_Q], hi[: wmap.N_Q])
        r = np.clip(np.asarray(weights["R"], dtype=np.float64), lo[wmap.N_Q:], hi[wmap.N_Q:])
        pose = None
        if self.space.pose and self.space.structure == "diag":
            pose = np.asarray(weights.get("pose", self.space.base_pose), dtype=np.float64)
        return self._unit(self.space.from_weights(q, r, pose))

    def _u_of_action(self, action: FloatArray) -> FloatArray:
        return self._u_of_weights(self.action_map.to_weights(np.asarray(action, dtype=np.float64)))

    def setup(self, env: gym.Env[Any, Any], seed: int | None) -> None:
        """Build the space of ``env``, a fresh GP, tell it the warm start's evaluations at ``t = 0`` and fit it.

        That fit (and torch's first-call costs in a fresh process) is made before the episode's first
        repetition, so :meth:`Tuner.run` does not count it as the tuner's own compute per repetition; its
        wall time is in the summary (``setup_s``).
        """
        start = time.perf_counter()
        initial = initial_weights_of(env) or {}
        base: dict[str, Any] = {"Q": [1.0] * wmap.N_Q, "R": [1.0] * wmap.N_R}
        if self.action_map.pose:
            base["pose"] = initial.get("pose", [0.1, 1.0])
        self.space = WeightSpace.for_env(env, structure=self.config.structure, weights=base)
        self._rng = np.random.default_rng(seed)
        self.t = 0
        self.n_warm = 0
        self._incumbent = None
        self._warm_u = None
        self._first_u = None
        n_e = int(np.prod(env.observation_space.shape or (1,)))
        self.gp = self._make_surrogate(n_e)
        self._setup_variant(n_e)
        if self.warm is not None:
            self._warm_u = self._u_of_weights(self.warm["weights"])
            for ev in self.warm.get("evaluations") or []:
                u = self._u_of_weights(ev["weights"])
                self._observe(u, np.asarray(ev["obs"], dtype=np.float64), float(ev["reward"]), warm=True)
                self._note(u, float(ev["reward"]), bool(ev["targets_met"]), online=False)
                self.n_warm += 1
        if self.gp.n:  # the fit on the offline data belongs to the preparation, before the episode's first part
            self.gp.fit()
        self.setup_time_s = time.perf_counter() - start

    def _setup_variant(self, n_e: int) -> None:  # noqa: B027  (an optional hook)
        """Per-variant state (after the GP is built, before the warm start is told)."""

    def initial_weights(self) -> dict[str, list[float]] | None:
        """The warm start's incumbent (the nominal-best weights), None without a warm start."""
        if self.warm is None:
            return None
        return self.full_weights({k: [float(x) for x in v] for k, v in self.warm["weights"].items()
                                  if k in ("Q", "R", "pose")})

    # ------------------------------------------------------------------ incumbent
    def _note(self, u: FloatArray, reward: float, met: bool, online: bool) -> None:
        """Keep ``u`` as the incumbent if it met every target and beats it (an episode's over an offline one)."""
        if not met:
            return
        cost, cur = -float(reward), self._incumbent
        if cur is None or int(online) > cur[0] or (int(online) == cur[0] and cost < cur[1]):
            self._incumbent = (int(online), cost, np.asarray(u, dtype=np.float64))

    @property
    def incumbent_u(self) -> FloatArray | None:
        """The incumbent (unit cube): lowest-cost met weights, the episode's first; else the warm start's."""
        if self._incumbent is not None:
            return self._incumbent[2]
        return self._warm_u

    # ------------------------------------------------------------------ candidates, acquisition
    def candidates(self) -> FloatArray:
        """The candidates: a grid (tied/ratio) and random points, in the trust region; points around the incumbent.

        With ``trust_radius < 1`` the grid keeps its points within the radius of a held observation and the
        random points are drawn in the trust box of random held observations, so that their number stays
        fixed in any dimension (uniform points of an 11-D box almost never fall near the data).
        """
        assert self.space is not None
        c, d = self.config, self.space.dim
        n_global = c.n_candidates - c.n_local
        parts: list[FloatArray] = []
        if self.config.structure in ("tied", "ratio"):
            per = max(int(np.floor(n_global ** (1.0 / d) * 0.75)), 2)
            axes = np.meshgrid(*[np.linspace(0.0, 1.0, per)] * d, indexing="ij")
            grid = np.stack([a.reshape(-1) for a in axes], axis=1)
            parts.append(grid)
            n_global -= len(grid)
        assert self.gp is not None
        n_random = max(n_global, 0)
        held = np.asarray(self.gp.U) if self.gp.n else np.zeros((0, d))
        if c.trust_radius < 1.0 and len(held):
            grid = np.concatenate(parts, axis=0) if parts else np.zeros((0, d))
            near = np.zeros(len(grid), dtype=bool)
            for k in range(0, len(held), 64):  # max-norm distance to the nearest held observation, in chunks
                gap = np.max(np.abs(grid[:, None, :] - held[None, k:k + 64, :]), axis=2)
                near |= np.any(gap <= c.trust_radius, axis=1)
            # the random points: uniform in the trust box of a random held observation (clipping keeps them there)
            picks = held[self._rng.integers(len(held), size=n_random)]
            boxed = np.clip(picks + self._rng.uniform(-c.trust_radius, c.trust_radius, (n_random, d)), 0.0, 1.0)
            U = np.concatenate([grid[near], boxed], axis=0)
        else:
            U = np.concatenate([*parts, self._rng.random((n_random, d))], axis=0)
        centre = self.incumbent_u
        if c.n_local and centre is not None:
            local = np.clip(centre + c.local_scale * self._rng.standard_normal((c.n_local, d)), 0.0, 1.0)
        else:
            local = self._rng.random((c.n_local, d))
        return np.concatenate([U, local, np.zeros((0, d)) if centre is None else centre[None, :]], axis=0)

    def _lcb(self, mu: FloatArray, sd: FloatArray) -> FloatArray:
        return mu - np.sqrt(self.config.beta) * sd

    def _propose(self) -> FloatArray:
        assert self.gp is not None
        U = self.candidates()
        mu, sd = self.gp.predict(U, self.t + 1)
        return U[int(np.argmin(self._lcb(mu[:, 0], sd[:, 0])))]

    def ask(self) -> FloatArray:
        """The next weights' action (the env's length: 9, or 11 on v1 with the pose held or tuned)."""
        self.purpose = "bo"
        u = self._propose()
        self.last_u = u
        assert self.space is not None
        return self.space.to_action(self._theta(u))

    # ------------------------------------------------------------------ observations
    def _observe(self, u: FloatArray, obs: FloatArray, reward: float, warm: bool = False) -> None:
        assert self.gp is not None
        self.gp.add(u, 0 if warm else self.t, np.array([self._y(obs, reward)]))

    def _y(self, obs: FloatArray, reward: float) -> float:
        return objective_target(self.config.objective, obs, reward)

    def tell(self, action: FloatArray, obs: FloatArray, reward: float, info: dict[str, Any]) -> None:
        """Tell the GP the repetition (at time ``t``, its 1-based index) and update the incumbent."""
        self.t += 1
        u = self._u_of_action(action)
        if self._first_u is None:
            self._first_u = u
        self._observe(u, np.asarray(obs, dtype=np.float64), float(reward))
        self._note(u, float(reward), bool(info.get("targets_met", False)), online=True)

    def summary(self) -> dict[str, Any]:
        """Space, warm-start size, GP size and fits, the fitted length scales, the setup's wall time."""
        gp = self.gp
        return {"structure": self.config.structure, "dims": None if self.space is None else self.space.dim,
                "setup_s": self.setup_time_s,
                "warm_points": self.n_warm, "gp_points": None if gp is None else gp.n,
                "gp_fits": None if gp is None else gp.n_fits,
                "lengthscales": None if gp is None else gp.lengthscales()}


class TVBOTuner(AdaptiveBOTuner):
    """``bo-tv``: TV-GP-UCB (Bogunovic et al., 2016); the kernel forgets at rate ``eps`` per repetition.

    Args:
        config: :class:`TVConfig` (set on training seeds >= 1000 only).
        warm: The warm start (offline points at ``t = 0``).
    """

    name = "bo-tv"

    def __init__(self, config: TVConfig | None = None, warm: Mapping[str, Any] | None = None) -> None:
        super().__init__(config or TVConfig(), warm)

    def _make_surrogate(self, n_e: int) -> Surrogate:
        """The GP of the cost, with the forgetting kernel in time."""
        assert isinstance(self.config, TVConfig)
        return self._surrogate(1, eps=self.config.eps)


class ETBOTuner(AdaptiveBOTuner):
    """``bo-et``: ET-GP-UCB (Brunzema et al., TMLR 2025); plain GP-UCB with an event-triggered reset.

    Args:
        config: :class:`ETConfig` (set on training seeds >= 1000 only).
        warm: The warm start.
    """

    name = "bo-et"

    def __init__(self, config: ETConfig | None = None, warm: Mapping[str, Any] | None = None) -> None:
        super().__init__(config or ETConfig(), warm)
        self.resets: list[int] = []
        self.residuals: list[float] = []
        self._streak = 0

    def _setup_variant(self, n_e: int) -> None:
        self.resets = []
        self.residuals = []
        self._streak = 0

    def _observe(self, u: FloatArray, obs: FloatArray, reward: float, warm: bool = False) -> None:
        assert self.gp is not None and isinstance(self.config, ETConfig)
        y = self._y(obs, reward)
        if not warm and self.gp.n > 0:
            mu, sd = self.gp.predict(u[None, :])
            z = abs(y - float(mu[0, 0])) / float(np.sqrt(sd[0, 0] ** 2 + self.gp.noise_var[0]))
            pinned = float(sd[0, 0]) <= self.config.confidence * float(self.gp.prior_sd[0])
            self.residuals.append(z)
            self._streak = self._streak + 1 if z > self.config.threshold and pinned else 0
            if self._streak >= self.config.patience:
                self.gp.add(u, self.t, np.array([y]))
                self.gp.forget(keep_last=self.config.patience)
                self.resets.append(self.t)
                self._streak = 0
                logger.debug("bo-et: residual %.2f > %.2f at repetition %d: data reset", z, self.config.threshold,
                             self.t)
                return
        self.gp.add(u, 0 if warm else self.t, np.array([y]))

    def summary(self) -> dict[str, Any]:
        """The shared summary and the repetitions at which the data were reset."""
        return {**super().summary(), "resets": list(self.resets)}


class SafeBOTuner(AdaptiveBOTuner):
    """``bo-safe``: SafeOpt-style; proposes only weights every error GP predicts in spec, else the incumbent.

    Args:
        config: :class:`SafeConfig` (set on training seeds >= 1000 only).
        warm: The warm start.
    """

    name = "bo-safe"

    def __init__(self, config: SafeConfig | None = None, warm: Mapping[str, Any] | None = None) -> None:
        super().__init__(config or SafeConfig(), warm)
        self.decisions: list[dict[str, Any]] = []
        self.n_e = 0

    def _make_surrogate(self, n_e: int) -> Surrogate:
        """One GP per error component and one of the cost, batched (error GPs' prior at least ``prior_error``)."""
        assert isinstance(self.config, SafeConfig)
        floor = np.concatenate([np.full(n_e, signed_log(self.config.prior_error)), [-np.inf]])
        return self._surrogate(n_e + 1, floor=floor)

    def _setup_variant(self, n_e: int) -> None:
        self.n_e = n_e
        self.decisions = []

    def _observe(self, u: FloatArray, obs: FloatArray, reward: float, warm: bool = False) -> None:
        assert self.gp is not None
        self.gp.add(u, 0 if warm else self.t, np.concatenate([signed_log(obs.reshape(-1)), [self._y(obs, reward)]]))

    def safe_mask(self, U: FloatArray, prediction: tuple[FloatArray, FloatArray] | None = None
                  ) -> tuple[NDArray[np.bool_], FloatArray]:
        """Which of ``U`` the error GPs predict in spec now, and their upper bounds ``(m, n_e)``.

        Args:
            U: Points of the unit cube.
            prediction: The GP's ``predict(U, t + 1)`` if already computed.
        """
        assert self.gp is not None and isinstance(self.config, SafeConfig)
        mu, sd = prediction if prediction is not None else self.gp.predict(U, self.t + 1)
        ucb = mu[:, : self.n_e] + np.sqrt(self.config.safety_beta) * sd[:, : self.n_e]
        return np.all(ucb <= 0.0, axis=1), ucb

    def _propose(self) -> FloatArray:
        assert self.gp is not None
        U = self.candidates()
        mu, sd = self.gp.predict(U, self.t + 1)
        safe, ucb = self.safe_mask(U, (mu, sd))
        if np.any(safe):
            lcb = np.where(safe, self._lcb(mu[:, -1], sd[:, -1]), np.inf)
            k = int(np.argmin(lcb))
            self.decisions.append({"t": self.t + 1, "kind": "safe", "n_safe": int(safe.sum()),
                                   "ucb_max": float(ucb[k].max())})
            return U[k]
        held = self.incumbent_u
        if held is None:  # nothing seen met the spec and no warm start: keep the first repetition's weights
            assert self._first_u is not None
            self.decisions.append({"t": self.t + 1, "kind": "initial", "n_safe": 0, "ucb_max": None})
            return np.asarray(self._first_u, dtype=np.float64)
        self.decisions.append({"t": self.t + 1, "kind": "incumbent", "n_safe": 0, "ucb_max": None})
        return np.asarray(held, dtype=np.float64)

    def summary(self) -> dict[str, Any]:
        """The shared summary and how often the incumbent was kept."""
        kinds = [d["kind"] for d in self.decisions]
        return {**super().summary(), "safe_proposals": kinds.count("safe"),
                "incumbent_kept": kinds.count("incumbent"), "initial_kept": kinds.count("initial")}
