"""The update law of the paper's iterative tuning, as pure functions (no env, no state).

* :func:`norm_optimal_update`: eq:ilc:closedform, ``dW = -(S^T alpha S + beta)^{-1} S^T alpha e``;
* :func:`secant_update`: the rank-one (projected Broyden) refresh of the sensitivity ``S`` from a
  step and the KPI change it produced;
* :func:`model_step`: the robust law's step: eq:ilc:closedform iterated on an offline model (the nominal
  sweep) offset by the measured errors, inside a trust interval.

:class:`agents.ilc.ILCTuner` applies them across repetitions; both are re-exported by
:mod:`agents.ilc`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def _as_matrix(m: ArrayLike, n: int, name: str) -> FloatArray:
    a = np.asarray(m, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.ndim == 1:
        if a.shape != (n,):
            raise ValueError(f"{name} as a diagonal must have {n} elements, got {a.shape}")
        a = np.diag(a)
    if a.shape != (n, n):
        raise ValueError(f"{name} must be ({n}, {n}) or a diagonal of {n}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} has non-finite elements")
    return a


def norm_optimal_update(e: ArrayLike, S: ArrayLike, alpha: ArrayLike, beta: ArrayLike) -> FloatArray:
    """The closed-form norm-optimal step ``dW = -(S^T alpha S + beta)^{-1} S^T alpha e``.

    It minimises ``||e + S dW||_alpha^2 + ||dW||_beta^2`` (eq:ilc:cost). Solved with a linear
    solve, never an explicit inverse.

    Args:
        e: KPI errors, shape ``(n_e,)``.
        S: Sensitivity ``de/dW``, shape ``(n_e, n_w)``.
        alpha: KPI weighting, ``(n_e, n_e)`` or its diagonal ``(n_e,)`` (or a scalar).
        beta: Step regularisation, ``(n_w, n_w)`` or its diagonal ``(n_w,)`` (or a scalar).

    Returns:
        ``dW``, shape ``(n_w,)``.

    Raises:
        ValueError: On inconsistent shapes, non-finite inputs, or a singular system
            (``S^T alpha S + beta`` must be positive definite: take ``beta > 0``).
    """
    e_ = np.asarray(e, dtype=np.float64).reshape(-1)
    S_ = np.asarray(S, dtype=np.float64)
    if S_.ndim != 2 or S_.shape[0] != e_.shape[0]:
        raise ValueError(f"S must be (n_e, n_w) with n_e = len(e) = {e_.shape[0]}, got {S_.shape}")
    if not (np.all(np.isfinite(e_)) and np.all(np.isfinite(S_))):
        raise ValueError("e and S must be finite")
    n_e, n_w = S_.shape
    A = _as_matrix(alpha, n_e, "alpha")
    B = _as_matrix(beta, n_w, "beta")
    H = S_.T @ A @ S_ + B
    g = S_.T @ A @ e_
    try:
        return np.asarray(-np.linalg.solve(H, g), dtype=np.float64)
    except np.linalg.LinAlgError as exc:
        raise ValueError("S^T alpha S + beta is singular; use a positive definite beta") from exc


def secant_update(
    S: ArrayLike, dw: ArrayLike, de: ArrayLike, previous_steps: ArrayLike | None = None, tol: float = 0.1
) -> FloatArray:
    """Rank-one secant correction of ``S`` after a step ``dw`` changed the errors by ``de``.

    The new matrix satisfies the secant condition ``S_new dw = de``. With ``previous_steps``
    (rows: earlier steps), the correction direction is ``dw`` made orthogonal to them (the
    projected Broyden update of Gay & Schnabel), so the secant conditions of those steps are
    kept as well: after ``n_w`` linearly independent steps on a linear map ``e = A w + b``,
    ``S_new == A`` exactly. When ``dw`` is (nearly) in the span of the previous steps (its
    orthogonal part is below ``tol * ||dw||``) the plain Broyden update
    ``S + (de - S dw) dw^T / (dw^T dw)`` is used instead.

    Args:
        S: Current sensitivity, ``(n_e, n_w)``.
        dw: The step, ``(n_w,)``.
        de: ``e_after - e_before``, ``(n_e,)``.
        previous_steps: Earlier steps whose secant conditions to keep, ``(k, n_w)``, or None.
        tol: Relative size below which the orthogonal part is considered zero.

    Returns:
        The corrected sensitivity (a new array).
    """
    S_ = np.array(S, dtype=np.float64)
    s = np.asarray(dw, dtype=np.float64).reshape(-1)
    y = np.asarray(de, dtype=np.float64).reshape(-1)
    if S_.shape != (y.shape[0], s.shape[0]):
        raise ValueError(f"S must be (len(de), len(dw)) = ({y.shape[0]}, {s.shape[0]}), got {S_.shape}")
    ss = float(s @ s)
    if ss == 0.0:
        return S_
    u = s.copy()
    P = None if previous_steps is None else np.asarray(previous_steps, dtype=np.float64).reshape(-1, s.shape[0])
    if P is not None and P.shape[0] > 0:
        q, _ = np.linalg.qr(P.T)  # orthonormal basis of the previous steps
        u = s - q @ (q.T @ s)
        if np.linalg.norm(u) < tol * np.sqrt(ss):
            u = s.copy()
    return S_ + np.outer(y - S_ @ s, u) / float(u @ s)


def model_step(
    e: ArrayLike,
    x: float,
    model: Callable[[float], FloatArray],
    residual: Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray]],
    alpha: ArrayLike,
    beta: float,
    radius: float,
    bounds: tuple[float, float],
    iterations: int = 200,
    tol: float = 1e-4,
    starts: Sequence[float] = (),
    use_offset: bool = True,
) -> tuple[float, FloatArray]:
    """The robust law's step in one parameter: eq:ilc:closedform iterated on an offline model, not on parts.

    The measured errors ``e`` at ``x`` fix the model's offset ``d = e - model(x)`` (what the plant does
    differently from the model), and the law's own update ``y <- y + dy``, ``dy = -(S^T alpha S + beta)^{-1}
    S^T alpha r(model(y) + d)`` with ``S`` the model's local slope at ``y``, runs on the model from ``y = x``
    until it settles, inside the trust interval ``[x - radius, x + radius]`` and ``bounds``. The plant then runs
    where it settled: each repetition is worth the many small regularised steps the paper's law would take
    one part each, and ``beta`` damps every inner step without pulling the end point back toward ``x``.
    A measured model need not be convex (a KPI may have a bump between two settings, where the iteration from
    ``x`` would settle on a local minimum): the iteration also runs from each of ``starts`` inside the interval
    (the model's own settings), and the end point with the smallest residual ``||r(model(y) + d)||_alpha`` is
    taken, the one nearest ``x`` among equals (``x`` itself included: no step when nothing does better).

    Args:
        e: The measured KPI errors at ``x``, ``(n_e,)``.
        x: The current parameter.
        model: The offline model's error vector at a parameter, ``(n_e,)``.
        residual: ``(e, S) -> (r, J)``: the law's residual of ``e`` and its Jacobian (the error mode).
        alpha: KPI weighting (diagonal ``(n_e,)``).
        beta: Step regularisation of every inner step (positive).
        radius: Trust radius (largest ``|dx|``).
        bounds: ``(lo, hi)`` of ``x + dx``.
        iterations: Most inner steps.
        tol: An inner step below this ends the iteration.
        starts: Further points to start the iteration from (those outside the interval are left out).
        use_offset: Set the model against ``e`` (False: ``e`` was measured with weights the model does not
            describe, and the step follows the model alone, ``d = 0``).

    Returns:
        ``(dx, S)``: the step, and the model's secant over it (``(n_e, 1)``; its local slope at ``x`` for a null
        step), the sensitivity the step was taken with.
    """
    e_ = np.asarray(e, dtype=np.float64).reshape(-1)
    a = np.asarray(alpha, dtype=np.float64).reshape(-1)
    offset = e_ - model(x) if use_offset else np.zeros_like(e_)
    lo, hi = max(bounds[0], x - radius), min(bounds[1], x + radius)
    h = 1e-3

    def slope(y: float) -> FloatArray:
        return ((model(y + h) - model(y - h)) / (2 * h)).reshape(-1, 1)

    def settle(y: float) -> float:
        for _ in range(iterations):
            r, J = residual(model(y) + offset, slope(y))
            y_new = float(np.clip(y + float(norm_optimal_update(r, J, a, np.array([beta]))[0]), lo, hi))
            done = abs(y_new - y) < tol
            y = y_new
            if done:
                break
        return y

    def size(y: float) -> float:
        r, _ = residual(model(y) + offset, np.zeros((e_.size, 1)))
        return float(np.sqrt(np.sum(a * r**2)))

    ends = [x, settle(x)] + [settle(float(s)) for s in starts if lo <= float(s) <= hi]
    y = min(ends, key=lambda v: (round(size(v), 12), abs(v - x)))
    dx = y - x
    S = slope(x) if abs(dx) < 1e-9 else ((model(y) - model(x)) / dx).reshape(-1, 1)
    return dx, S


__all__ = ["model_step", "norm_optimal_update", "secant_update"]
