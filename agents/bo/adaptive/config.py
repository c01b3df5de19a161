"""Hyper-parameters of the adaptive BO tuners (:mod:`agents.bo.adaptive`), as frozen dataclasses.

Every value here is a *default*: set them on training seeds (>= 1000, the benchmark's
``OFFLINE_SEED`` on) only, never on the held-out seeds 0-4 (or any seed a comparison reports).
``eps``, ``threshold``/``patience`` and ``safety_beta`` were set so, by the selection study
(:mod:`agents.benchmark.hyper`, ``scripts/select_bo.py``) on training seeds 1000-1001 of the 1-layer v1 task
(docs/results/v1.md, "Hyper-parameters of the adaptive BO, set on training seeds"); the other fields were chosen on
the analytic stand-in env of the tests and not swept.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

#: Parameterisations the adaptive tuners work in (:class:`agents.space.WeightSpace` structures).
STRUCTURES: tuple[str, ...] = ("tied", "ratio", "diag")
#: What the objective's GP models (:attr:`GPConfig.objective`).
OBJECTIVES: tuple[str, ...] = ("worst", "cost")


def _int(name: str, value: Any, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= int(value) <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")


def _real(name: str, value: Any, lo: float, hi: float, open_lo: bool = False, open_hi: bool = False) -> None:
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        v = float(value)
        ok = (v > lo if open_lo else v >= lo) and (v < hi if open_hi else v <= hi)
    if not ok:
        left, right = "(" if open_lo else "[", ")" if open_hi else "]"
        raise ValueError(f"{name} must be a finite number in {left}{lo:g}, {hi:g}{right}, got {value!r}")


@dataclass(frozen=True)
class GPConfig:
    """What every adaptive BO tuner shares: the space, the GP, the UCB and the candidate set.

    Set these on training seeds (>= 1000) only; do not tune them on the held-out seeds 0-4.

    Attributes:
        structure: ``"tied"`` (default: 2 parameters, the log10 scales of Q and of R; the pose weights
            held at the env's initial pose), ``"ratio"`` (1: log10(Q/R)) or ``"diag"`` (9, or 11 on
            ``TetraWinding-v1`` with the pose weights). ``tied`` by default because on v1 the overall
            Q/R scale against the held pose weights is a real degree of freedom that ``ratio`` drops,
            while it costs one GP dimension only; the nominal-best sweep and offline tied BO lie in it.
        beta: UCB exploration: a proposal minimises ``mu - sqrt(beta) sigma`` of the modelled cost.
        n_candidates: Size of the fixed candidate set the acquisition is maximised over (a grid of the
            tied/ratio space or random points, plus :attr:`n_local` points around the incumbent).
        n_local: Of those, points drawn around the incumbent (Gaussian, :attr:`local_scale` in unit-cube
            coordinates).
        local_scale: Standard deviation of the local points, as a fraction of each parameter's range.
        trust_radius: Candidates lie within this distance (unit-cube, max-norm) of a held observation (the
            incumbent's neighbours always count): the search widens as the data do, instead of spending
            real parts on weights decades away from anything seen (1.0: the whole box).
        objective: What the GP of the objective models: ``"worst"`` (default), ``g(max_i e_i)`` with
            ``g(e) = sign(e) log(1 + |e|)``, the worst normalised error: at most 0 exactly when every target
            is met, lower with more margin; or ``"cost"``, ``log(1 + cost)`` of the env's cost
            ``sum_i w_i e_i^2`` (as :mod:`agents.bo`), which also penalises errors below their target, so
            that its minimiser sits on the edge of the spec.
        refit_every: Refit the GP's hyper-parameters (marginal likelihood) after this many new
            observations; in between, the GP is conditioned on the new data with the hyper-parameters
            held (this keeps the tuner's own compute per repetition bounded).
        fit_maxiter: L-BFGS iterations of one hyper-parameter fit.
        noise_floor: Lower bound of the GP's noise variance (of the standardised targets).
        lengthscale_min: Lower bound of the Matern 5/2 length scales (unit-cube coordinates).
        lengthscale_max: Upper bound of the length scales.
        pessimistic: The GPs' prior mean is the worst value observed (weights far from the data are
            predicted bad, so the UCB does not spend real parts on the corners of the box and ``bo-safe``'s
            error GPs predict them out of spec); False: the data's mean (plain GP-UCB).
        torch_threads: torch's intra-op threads while the GP computes (restored after): 1, since the
            benchmark runs one simulation per core and more threads only contend (measured: 10 ms per ask
            with 1, 340 ms with torch's default of 2, on a loaded 2-core machine).
    """

    structure: str = "tied"
    beta: float = 2.0
    n_candidates: int = 512
    n_local: int = 64
    trust_radius: float = 0.2
    objective: str = "worst"
    local_scale: float = 0.05
    refit_every: int = 10
    fit_maxiter: int = 60
    noise_floor: float = 1e-4
    lengthscale_min: float = 0.02
    lengthscale_max: float = 5.0
    pessimistic: bool = True
    torch_threads: int = 1

    def __post_init__(self) -> None:
        """Validate the fields.

        Raises:
            ValueError: Naming the field and its accepted values.
        """
        if not isinstance(self.structure, str) or self.structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {STRUCTURES}, got {self.structure!r}")
        _real("beta", self.beta, 0.0, 1e4)
        _int("n_candidates", self.n_candidates, 8, 100_000)
        _int("n_local", self.n_local, 0, 100_000)
        if self.n_local >= self.n_candidates:
            raise ValueError(f"n_local must be smaller than n_candidates ({self.n_candidates}), got {self.n_local}")
        _real("local_scale", self.local_scale, 0.0, 1.0, open_lo=True)
        _real("trust_radius", self.trust_radius, 0.0, 1.0, open_lo=True)
        if not isinstance(self.objective, str) or self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        _int("refit_every", self.refit_every, 1, 100_000)
        _int("fit_maxiter", self.fit_maxiter, 1, 10_000)
        _real("noise_floor", self.noise_floor, 0.0, 1.0, open_lo=True)
        _real("lengthscale_min", self.lengthscale_min, 0.0, 100.0, open_lo=True)
        _real("lengthscale_max", self.lengthscale_max, 0.0, 1000.0, open_lo=True)
        if not isinstance(self.pessimistic, bool):
            raise ValueError(f"pessimistic must be True or False, got {self.pessimistic!r}")
        _int("torch_threads", self.torch_threads, 1, 1024)
        if self.lengthscale_max <= self.lengthscale_min:
            raise ValueError(f"lengthscale_max must exceed lengthscale_min ({self.lengthscale_min}), "
                             f"got {self.lengthscale_max}")


@dataclass(frozen=True)
class TVConfig(GPConfig):
    """``bo-tv`` (TV-GP-UCB): the GP's kernel of two observations decays as ``(1 - eps)^(|t - t'| / 2)``.

    Set on training seeds (>= 1000) only.

    Attributes:
        eps: Forgetting rate per repetition, in (0, 1): after ``n`` repetitions an observation's
            correlation with the present is ``(1 - eps)^(n / 2)`` (offline points sit at ``t = 0``).
            0.1: the best yield of the selection study on training seeds
            (``python scripts/select_bo.py --env TetraWinding-v1 --layers 1 --seeds 1000 1001``; its table and
            candidates: docs/results/v1.md).
    """

    eps: float = 0.1

    def __post_init__(self) -> None:
        """Validate the fields (see :class:`GPConfig`; ``eps`` in (0, 1)).

        Raises:
            ValueError: Naming the field and its accepted values.
        """
        super().__post_init__()
        _real("eps", self.eps, 0.0, 1.0, open_lo=True, open_hi=True)


@dataclass(frozen=True)
class ETConfig(GPConfig):
    """``bo-et`` (ET-GP-UCB): forget the data when an observation is too far from the GP's prediction.

    Set on training seeds (>= 1000) only.

    Attributes:
        threshold: A surprise is when ``|y - mu(x)| / sqrt(sigma(x)^2 + noise)`` of a new observation
            (its standardised residual against the prediction made before it is added) exceeds this;
            after :attr:`patience` surprises in a row the data are forgotten but for the newest points
            (the hyper-parameters are kept). ``patience=1`` with ``confidence=1`` is the paper's trigger.
        confidence: The test counts only where the data pin the GP down: its posterior standard deviation
            there at most this fraction of the prior's. A surprise where the GP extrapolated (e.g. past
            the stability cliff, which a smooth kernel cannot foresee) is model error, not a change of
            the plant, and resetting on it would forget good data (measured on the stand-in env: without
            this rule, calm episodes reset every few repetitions).
        patience: The reset fires after this many surprises in a row (a change of the plant persists, a
            model error is learnt once its point is in the data); the newest ``patience`` points are kept.

    ``threshold`` 4 with ``patience`` 2: kept by the selection study on training seeds (``python
    scripts/select_bo.py --env TetraWinding-v1 --layers 1 --seeds 1000 1001``; its table: docs/results/v1.md), where
    a tie stays with the default; ``confidence`` was not swept.
    """

    threshold: float = 4.0
    confidence: float = 0.5
    patience: int = 2

    def __post_init__(self) -> None:
        """Validate the fields (see :class:`GPConfig`; ``threshold`` positive, ``confidence`` in (0, 1],
        ``patience`` a positive integer).

        Raises:
            ValueError: Naming the field and its accepted values.
        """
        super().__post_init__()
        _real("threshold", self.threshold, 0.0, 1e6, open_lo=True)
        _real("confidence", self.confidence, 0.0, 1.0, open_lo=True)
        _int("patience", self.patience, 1, 1000)


@dataclass(frozen=True)
class SafeConfig(GPConfig):
    """``bo-safe`` (SafeOpt logic): one GP per component of e; propose only what every GP predicts in spec.

    Set on training seeds (>= 1000) only.

    Attributes:
        safety_beta: A candidate is safe when ``mu_i + sqrt(safety_beta) sigma_i <= 0`` for every
            component ``i`` of the (sign-preserving log-transformed) error vector; among the safe ones
            the proposal minimises the lower bound ``mu - sqrt(beta) sigma`` of the modelled cost.
            4: kept by the selection study on training seeds (``python scripts/select_bo.py --env TetraWinding-v1
            --layers 1 --seeds 1000 1001``; its table: docs/results/v1.md): 9 was one repetition better, within
            which the study keeps a default.
        prior_error: With ``pessimistic``, the least prior mean of every error GP, as a value of ``e``
            (positive: out of spec), so that weights far from the data are never predicted safe.
        refit_every: As :class:`GPConfig`, 20 here: one fit of the batched error GPs costs several
            times that of one GP.
    """

    safety_beta: float = 4.0
    prior_error: float = 1.0
    refit_every: int = 20

    def __post_init__(self) -> None:
        """Validate the fields (see :class:`GPConfig`; ``safety_beta`` non-negative).

        Raises:
            ValueError: Naming the field and its accepted values.
        """
        super().__post_init__()
        _real("safety_beta", self.safety_beta, 0.0, 1e4)
        _real("prior_error", self.prior_error, 0.0, 1e4, open_lo=True)
