"""The GP surrogate of the adaptive BO tuners: BoTorch's ``SingleTaskGP`` fitted now and then, conditioned always.

:class:`Surrogate` holds observations ``(u, t, y)``: ``u`` in the unit cube (the tuner's parameters),
``t`` the repetition they were made at (offline ones at 0), ``y`` a vector of ``n_out`` targets (one
independent GP each, batched). Its kernel is ``s^2 Matern52_ARD(u, u')`` (``s`` at most 2 standard deviations
of the data), times ``(1 - eps)^(|t - t'| / 2)`` when it forgets (TV-GP-UCB; a positive definite
exponential kernel in t).

Cost per repetition is kept bounded: the hyper-parameters (length scales, output scale, noise, mean)
maximise the marginal likelihood (``botorch.fit.fit_gpytorch_mll``, warm-started from the previous fit)
only every ``refit_every`` new observations; the posterior in between is the exact GP conditioned on
all the data with the hyper-parameters held (one Cholesky factor of the ``n x n`` kernel matrix, reused
for every candidate). Targets are standardised per output at each fit.

Needs torch and BoTorch (the ``safebo`` extra), imported when a surrogate is built.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.optional import require

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

_HINT = ("the adaptive BO tuners (bo-tv, bo-et, bo-safe) need BoTorch and torch: pip install 'botorch>=0.12' "
         "'torch>=2.2' (or the 'safebo' extra: pip install -e '.[safebo]')")


def require_botorch() -> Any:
    """The ``botorch`` module, or an ImportError that names the extra to install."""
    require("torch", _HINT)
    return require("botorch", _HINT)


_TIME_KERNEL: Any = None


def _time_kernel_class() -> Any:
    """gpytorch kernel ``exp(-rate |t - t'|)`` on one input column (built once, after the lazy import)."""
    global _TIME_KERNEL
    if _TIME_KERNEL is None:
        import torch
        from gpytorch.kernels import Kernel

        class TimeDecayKernel(Kernel):  # type: ignore[misc]
            """``(1 - eps)^(|t - t'| / 2)`` on the time column (no trainable parameters)."""

            def __init__(self, eps: float, **kwargs: Any) -> None:
                super().__init__(**kwargs)
                self.rate = -0.5 * math.log1p(-eps)

            def forward(self, x1: Any, x2: Any, diag: bool = False, **params: Any) -> Any:
                if diag:
                    return torch.exp(-self.rate * (x1[..., 0] - x2[..., 0]).abs())
                return torch.exp(-self.rate * (x1[..., :, 0:1] - x2[..., :, 0].unsqueeze(-2)).abs())

        _TIME_KERNEL = TimeDecayKernel
    return _TIME_KERNEL


class Surrogate:
    """Independent GPs of ``n_out`` targets over the unit cube (module docstring).

    Args:
        dim: Dimension of ``u``.
        n_out: Number of targets (GPs).
        eps: Forgetting rate of the time kernel (None: no time input, a plain GP).
        refit_every: New observations between hyper-parameter fits.
        fit_maxiter: L-BFGS iterations per fit.
        noise_floor: Lower bound of the noise variance (standardised units).
        lengthscale_bounds: Bounds of the length scales.
        pessimistic: The prior mean of each target is the worst (largest) value observed, at least ``floor``
            (weights far from every observation are predicted bad: GP-UCB does not spend parts on the
            corners of the box, and an error GP predicts them out of spec); False: the data's mean, fitted.
        floor: Per target, the least prior mean of ``pessimistic`` (original units; None: no floor).
        threads: torch's intra-op threads while the surrogate computes (restored after each call): 1 by
            default, since a benchmark runs one simulation per core and torch's thread pool then only contends.
    """

    def __init__(self, dim: int, n_out: int, *, eps: float | None = None, refit_every: int = 10,
                 fit_maxiter: int = 60, noise_floor: float = 1e-4,
                 lengthscale_bounds: tuple[float, float] = (0.02, 5.0), threads: int = 1,
                 pessimistic: bool = True, floor: FloatArray | None = None) -> None:
        require_botorch()
        import torch

        self.dim, self.n_out, self.eps = dim, n_out, eps
        self.refit_every, self.fit_maxiter, self.noise_floor = refit_every, fit_maxiter, noise_floor
        self.lengthscale_bounds, self.threads = lengthscale_bounds, threads
        self.pessimistic = pessimistic
        self.floor = np.full(n_out, -np.inf) if floor is None else np.asarray(floor, dtype=np.float64).reshape(n_out)
        self._torch = torch
        self.U: list[FloatArray] = []
        self.T: list[float] = []
        self.Y: list[FloatArray] = []
        self.y_mean = np.zeros(n_out)
        self.y_std = np.ones(n_out)
        self.n_fits = 0
        self._since_fit = 0
        self._model: Any = None
        self._cache: Any = None

    @contextmanager
    def _threads(self) -> Iterator[None]:
        """torch's intra-op threads set to :attr:`threads` for the block (restored after)."""
        before = self._torch.get_num_threads()
        if before != self.threads:
            self._torch.set_num_threads(self.threads)
        try:
            yield
        finally:
            if before != self.threads:
                self._torch.set_num_threads(before)

    # ------------------------------------------------------------------ data
    @property
    def n(self) -> int:
        """Number of observations held."""
        return len(self.U)

    def add(self, u: FloatArray, t: float, y: FloatArray) -> None:
        """Hold one more observation."""
        self.U.append(np.asarray(u, dtype=np.float64).reshape(self.dim))
        self.T.append(float(t))
        self.Y.append(np.asarray(y, dtype=np.float64).reshape(self.n_out))
        self._since_fit += 1
        self._cache = None

    def forget(self, keep_last: int = 1) -> None:
        """Forget all but the newest ``keep_last`` observations (the hyper-parameters are kept)."""
        k = max(int(keep_last), 0)
        self.U, self.T, self.Y = self.U[len(self.U) - k:], self.T[len(self.T) - k:], self.Y[len(self.Y) - k:]
        self._since_fit = 0
        self._cache = None

    def _inputs(self, U: FloatArray, t: FloatArray) -> Any:
        x = np.asarray(U, dtype=np.float64).reshape(-1, self.dim)
        if self.eps is not None:
            x = np.concatenate([x, np.asarray(t, dtype=np.float64).reshape(-1, 1)], axis=1)
        return self._torch.as_tensor(x, dtype=self._torch.float64)

    # ------------------------------------------------------------------ the model
    def _build(self, X: Any, Ys: Any) -> Any:
        import torch
        from botorch.models import SingleTaskGP
        from gpytorch.constraints import GreaterThan, Interval
        from gpytorch.kernels import MaternKernel, ScaleKernel
        from gpytorch.likelihoods import GaussianLikelihood
        from gpytorch.means import ZeroMean

        bs = torch.Size([self.n_out]) if self.n_out > 1 else torch.Size([])
        lo, hi = self.lengthscale_bounds
        base: Any = MaternKernel(nu=2.5, ard_num_dims=self.dim, batch_shape=bs, active_dims=tuple(range(self.dim)),
                                 lengthscale_constraint=Interval(lo, hi))
        if self.eps is not None:
            base = base * _time_kernel_class()(self.eps, active_dims=(self.dim,), batch_shape=bs)
        covar = ScaleKernel(base, batch_shape=bs, outputscale_constraint=Interval(0.05, 4.0))
        lik = GaussianLikelihood(batch_shape=bs, noise_constraint=GreaterThan(self.noise_floor))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # botorch's input-scaling hints: t is a raw repetition index on purpose
            extra = {"mean_module": ZeroMean(batch_shape=bs)} if self.pessimistic else {}
            model = SingleTaskGP(X, Ys, likelihood=lik, covar_module=covar, outcome_transform=None, **extra)
        if self._model is not None:  # warm start from the previous hyper-parameters
            model.load_state_dict({k: v for k, v in self._model.state_dict().items() if not k.startswith("train")
                                   and not k.startswith("model.train")}, strict=False)
        return model

    def _targets(self) -> Any:
        Ys = (np.asarray(self.Y) - self.y_mean) / self.y_std
        return self._torch.as_tensor(Ys, dtype=self._torch.float64).reshape(-1, self.n_out)

    def fit(self) -> None:
        """Standardise the targets and refit the hyper-parameters by the marginal likelihood (warm-started)."""
        with self._threads():
            self._fit()

    def _fit(self) -> None:
        """Standardise the targets and refit the hyper-parameters by the marginal likelihood (warm-started)."""
        from botorch.fit import fit_gpytorch_mll
        from gpytorch.mlls import ExactMarginalLogLikelihood

        Y = np.asarray(self.Y)
        self.y_mean = np.maximum(Y.max(axis=0), self.floor) if self.pessimistic else Y.mean(axis=0)
        # the scale: the data's spread, at least the prior mean's distance from their mean (a pessimistic prior
        # mean sits within two output scales of the data) and 1e-3 (a flat target)
        spread = Y.std(axis=0) if len(Y) > 1 else np.zeros(self.n_out)
        self.y_std = np.maximum(np.maximum(spread, np.abs(self.y_mean - Y.mean(axis=0))), 1e-3)
        X = self._inputs(np.asarray(self.U), np.asarray(self.T))
        model = self._build(X, self._targets())
        if self.n >= 3:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model),
                                     optimizer_kwargs={"options": {"maxiter": self.fit_maxiter}})
                self.n_fits += 1
            except Exception as exc:  # botorch's ModelFittingError and linear-algebra failures: keep the last fit
                logger.warning("GP hyper-parameter fit failed (%s); keeping the previous hyper-parameters", exc)
                if self._model is not None:
                    model = self._build(X, self._targets())
        model.eval()
        self._model = model
        self._since_fit = 0
        self._cache = None

    def _ensure(self) -> None:
        if (self._model is None or self._since_fit >= self.refit_every) and self.n > 0:
            self._fit()
        if self._cache is None and self.n > 0:
            torch = self._torch
            with torch.no_grad():
                X = self._inputs(np.asarray(self.U), np.asarray(self.T))
                K = self._batched(self._model.covar_module(X).to_dense())
                noise = self._model.likelihood.noise.reshape(self.n_out, 1, 1)
                eye = torch.eye(self.n, dtype=torch.float64)
                jitter = 1e-8
                while True:
                    L, info = torch.linalg.cholesky_ex(K + (noise + jitter) * eye)
                    if int(info.max()) == 0 or jitter > 1.0:
                        break
                    jitter *= 10.0
                r = self._targets().T.unsqueeze(-1) - torch.as_tensor(self._const()).reshape(self.n_out, 1, 1)
                self._cache = (X, L, torch.cholesky_solve(r, L))

    def _const(self) -> FloatArray:
        """The GP's constant prior mean per target (standardised units; 0 when pessimistic)."""
        c = getattr(self._model.mean_module, "constant", None)
        return np.zeros(self.n_out) if c is None else c.detach().numpy().reshape(self.n_out).astype(np.float64)

    def _batched(self, t: Any) -> Any:
        return t.reshape(self.n_out, *t.shape[-2:]) if t.dim() >= 2 else t

    @property
    def noise_var(self) -> FloatArray:
        """The noise variance of each target (original units)."""
        with self._threads():
            self._ensure()
        if self._model is None:
            return np.full(self.n_out, self.noise_floor) * self.y_std**2
        return self._model.likelihood.noise.detach().numpy().reshape(self.n_out) * self.y_std**2

    @property
    def prior_sd(self) -> FloatArray:
        """The prior standard deviation of each target's latent function (original units)."""
        with self._threads():
            self._ensure()
        if self._model is None:
            return np.asarray(self.y_std, dtype=np.float64)
        scale = self._model.covar_module.outputscale.detach().numpy().reshape(self.n_out)
        return np.sqrt(scale) * self.y_std  # type: ignore[no-any-return]

    def predict(self, U: FloatArray, t: float = 0.0) -> tuple[FloatArray, FloatArray]:
        """Posterior mean and standard deviation of the latent functions at ``U`` (``(m, n_out)`` each), at ``t``."""
        with self._threads():
            return self._predict(U, t)

    def _predict(self, U: FloatArray, t: float) -> tuple[FloatArray, FloatArray]:
        self._ensure()
        U = np.asarray(U, dtype=np.float64).reshape(-1, self.dim)
        m = len(U)
        if self._model is None:  # no data at all: a unit prior around the (unset) standardisation
            return np.tile(self.y_mean, (m, 1)), np.tile(self.y_std, (m, 1))
        torch = self._torch
        with torch.no_grad():
            Xc = self._inputs(U, np.full(m, float(t)))
            const = self._const().reshape(self.n_out, 1)
            scale = self._model.covar_module.outputscale.detach().numpy().reshape(self.n_out, 1)
            if self._cache is None:
                mu, var = np.tile(const, (1, m)), np.tile(scale, (1, m))
            else:
                X, L, alpha = self._cache
                Ks = self._batched(self._model.covar_module(X, Xc).to_dense())  # (n_out, n, m)
                mu = (Ks.transpose(-1, -2) @ alpha).squeeze(-1).numpy() + const
                V = torch.linalg.solve_triangular(L, Ks, upper=False)
                var = scale - (V**2).sum(dim=-2).numpy()
        sd = np.sqrt(np.maximum(var, 1e-12))
        return (mu * self.y_std[:, None] + self.y_mean[:, None]).T, (sd * self.y_std[:, None]).T

    def lengthscales(self) -> list[list[float]]:
        """The fitted length scales per target (empty before any fit)."""
        if self._model is None:
            return []
        k = self._model.covar_module.base_kernel
        k = k.kernels[0] if hasattr(k, "kernels") else k
        return k.lengthscale.detach().numpy().reshape(self.n_out, self.dim).tolist()  # type: ignore[no-any-return]
