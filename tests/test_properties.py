"""Property-based tests (hypothesis) of the pure, fast parts of the package.

* the action <-> weights map (``winding_env/envs/weights.py``) and the tuners' parameter spaces
  (``agents/space.py``);
* the KPIs and the error vector (``winding_env/kpi.py``) on synthetic repetition logs;
* the closed-form IK (``winding_env/robot/ik.py``) against the DH product (``robot/dh.py``);
* the ILC law (``agents/ilc/law.py``).

Every test runs a fixed, derandomised set of examples with no example database, so a run in CI
draws exactly what a run on a laptop draws. Tolerances are stated in units of the float64 machine
epsilon ``EPS`` where they come from rounding alone; each one says why it is the size it is.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

from agents.ilc.law import norm_optimal_update, secant_update
from agents.space import SCALES, STRUCTURES, WeightSpace
from winding_env.envs import weights as wmap
from winding_env.kpi import ERROR_NAMES, KpiTargets, compute_kpis, error_vector, targets_met, weighted_cost
from winding_env.robot.dh import UR10E_DH, dh_forward
from winding_env.robot.ik import DEFAULT_Q_MAX, DEFAULT_Q_MIN, ik_closest, inverse_kinematics
from winding_env.trajectory import RepetitionLog

EPS = float(np.finfo(np.float64).eps)
TWO_PI = 2.0 * math.pi


#: Examples per property, sized so that the whole file costs a few seconds of CPU: the cheap
#: vector maps, the weight spaces, the synthetic logs (the costliest draws), the IK, the ILC law.
N_CHEAP, N_SPACE, N_LOGS, N_IK, N_ILC = 80, 60, 40, 150, 60


def _props(max_examples: int) -> settings:
    """Settings of one property: derandomised, no database, no deadline (numpy start-up varies)."""
    return settings(max_examples=max_examples, derandomize=True, database=None, deadline=None)


# ================================================================== the action <-> weights map
W_LO, W_HI = wmap.weight_bounds()
LOG_LO, LOG_HI = np.log10(W_LO), np.log10(W_HI)

#: |a - a'| after action -> weights -> action. The chain is four rounded operations on log10-weights
#: of magnitude <= 6 (affine map, 10**x, log10, affine map back): about 3 ulp(6) = 3 * 8.9e-16 in
#: log10 space, divided by the half-range of 3 decades, i.e. ~4 EPS in the action; twice that here.
ACTION_TOL = 8 * EPS
#: Relative |w - w'| / w after weights -> action -> weights: the action error above (<= 4 EPS)
#: times d(log w)/da = 3 ln 10 ~ 6.9 gives ~28 EPS; rounded up to 32 EPS.
WEIGHT_RTOL = 32 * EPS

actions = arrays(np.float64, wmap.N_WEIGHTS, elements=st.floats(-1.0, 1.0))


@st.composite
def in_bound_weights(draw: st.DrawFn) -> np.ndarray:
    """Nine weights inside their bounds, log-uniformly spread (plus the bounds themselves)."""
    logs = [draw(st.floats(float(lo), float(hi))) for lo, hi in zip(LOG_LO, LOG_HI, strict=True)]
    return np.clip(10.0 ** np.array(logs), W_LO, W_HI)


@_props(N_CHEAP)
@given(a=actions)
def test_action_round_trip_is_exact_to_a_few_ulps(a: np.ndarray) -> None:
    q, r = wmap.action_to_weights(a)
    assert q.shape == (wmap.N_Q,) and r.shape == (wmap.N_R,)
    w = np.concatenate([q, r])
    assert np.all(w >= W_LO) and np.all(w <= W_HI)
    np.testing.assert_allclose(wmap.weights_to_action(q, r), a, rtol=0.0, atol=ACTION_TOL)


@_props(N_CHEAP)
@given(w=in_bound_weights())
def test_weights_round_trip_is_exact_to_a_few_ulps(w: np.ndarray) -> None:
    a = wmap.weights_to_action(w[: wmap.N_Q], w[wmap.N_Q :])
    assert np.all(np.abs(a) <= 1.0)
    np.testing.assert_allclose(np.concatenate(wmap.action_to_weights(a)), w, rtol=WEIGHT_RTOL, atol=0.0)


@_props(N_CHEAP)
@given(a=actions, i=st.integers(0, wmap.N_WEIGHTS - 1), other=st.floats(-1.0, 1.0))
def test_action_to_weights_is_monotone_per_element(a: np.ndarray, i: int, other: float) -> None:
    """Raising one element of the action raises that weight only; the inverse is monotone too."""
    b = a.copy()
    b[i] = other
    lo_a, hi_a = (a, b) if a[i] <= b[i] else (b, a)
    w_lo = np.concatenate(wmap.action_to_weights(lo_a))
    w_hi = np.concatenate(wmap.action_to_weights(hi_a))
    assert w_lo[i] <= w_hi[i]
    if hi_a[i] - lo_a[i] > 1e-12:  # a clearly larger action gives a strictly larger weight
        assert w_lo[i] < w_hi[i]
    np.testing.assert_array_equal(np.delete(w_lo, i), np.delete(w_hi, i))
    a_lo = wmap.weights_to_action(w_lo[: wmap.N_Q], w_lo[wmap.N_Q :])
    a_hi = wmap.weights_to_action(w_hi[: wmap.N_Q], w_hi[wmap.N_Q :])
    assert a_lo[i] <= a_hi[i]


@_props(N_CHEAP)
@given(a=actions, ends=arrays(np.int8, wmap.N_WEIGHTS, elements=st.sampled_from([-1, 0, 1])))
def test_plus_minus_one_map_to_the_bounds(a: np.ndarray, ends: np.ndarray) -> None:
    a = np.where(ends != 0, ends.astype(float), a)
    w = np.concatenate(wmap.action_to_weights(a))
    np.testing.assert_allclose(w[ends == -1], W_LO[ends == -1], rtol=2 * EPS)
    np.testing.assert_allclose(w[ends == 1], W_HI[ends == 1], rtol=2 * EPS)
    back = wmap.weights_to_action(w[: wmap.N_Q], w[wmap.N_Q :])
    np.testing.assert_array_equal(back[ends != 0], a[ends != 0])  # clipped onto +-1 exactly


bad_action_values = st.one_of(
    st.floats(min_value=1.0, exclude_min=True),  # includes +inf
    st.floats(max_value=-1.0, exclude_max=True),  # includes -inf
    st.just(math.nan),
)


@_props(N_CHEAP)
@given(a=actions, i=st.integers(0, wmap.N_WEIGHTS - 1), bad=bad_action_values)
def test_action_outside_the_box_or_not_finite_raises(a: np.ndarray, i: int, bad: float) -> None:
    a[i] = bad
    with pytest.raises(ValueError, match="action"):
        wmap.action_to_weights(a)


@_props(N_CHEAP)
@given(
    a=arrays(
        np.float64,
        array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5).filter(lambda s: math.prod(s) != wmap.N_WEIGHTS),
        elements=st.floats(-1.0, 1.0),
    )
)
def test_action_of_the_wrong_size_raises(a: np.ndarray) -> None:
    with pytest.raises(ValueError, match="9 elements"):
        wmap.action_to_weights(a)


@st.composite
def out_of_bound_weight(draw: st.DrawFn, i: int) -> float:
    """A value that is not an admissible weight ``i``: beyond a bound (past the 1e-12 slack), <= 0, inf or NaN."""
    return draw(
        st.one_of(
            st.floats(max_value=float(W_LO[i]) * (1.0 - 1e-9)),  # includes 0, negatives and -inf
            st.floats(min_value=float(W_HI[i]) * (1.0 + 1e-9)),  # includes +inf
            st.just(math.nan),
        )
    )


@_props(N_CHEAP)
@given(w=in_bound_weights(), data=st.data())
def test_weights_outside_the_bounds_or_not_finite_raise(w: np.ndarray, data: st.DataObject) -> None:
    i = data.draw(st.integers(0, wmap.N_WEIGHTS - 1))
    w[i] = data.draw(out_of_bound_weight(i))
    with pytest.raises(ValueError, match="weights"):
        wmap.weights_to_action(w[: wmap.N_Q], w[wmap.N_Q :])


@_props(N_CHEAP)
@given(n_q=st.integers(0, 8), n_r=st.integers(0, 8))
def test_weights_of_the_wrong_size_raise(n_q: int, n_r: int) -> None:
    assume((n_q, n_r) != (wmap.N_Q, wmap.N_R))
    with pytest.raises(ValueError, match="diag"):
        wmap.weights_to_action(np.full(n_q, 10.0), np.full(n_r, 0.1))


# ------------------------------------------------------------------ the tuners' WeightSpace
#: |theta - theta'| on the log10 scale: log10(10**t) costs ~ulp(6) + EPS / ln 10, the tied
#: mean of the log-multipliers a few ulp(6) more; 16 EPS = 3.6e-15 bounds both.
THETA_LOG_TOL = 16 * EPS
#: Relative |theta - theta'| / theta on the raw scale: the log-space error above times ln 10.
THETA_RAW_RTOL = 64 * EPS


@st.composite
def weight_spaces(draw: st.DrawFn, structures: tuple[str, ...] = STRUCTURES) -> WeightSpace:
    """Any structure and scale; for "tied", a random base diagonal inside the bounds."""
    structure = draw(st.sampled_from(structures))
    scale = draw(st.sampled_from(SCALES if structure != "ratio" else ("log10",)))  # ratio: log10 only
    base = draw(in_bound_weights())
    return WeightSpace(
        structure=structure,
        scale=scale,
        base_q=tuple(base[: wmap.N_Q].tolist()),
        base_r=tuple(base[wmap.N_Q :].tolist()),
    )


@st.composite
def space_and_theta(draw: st.DrawFn) -> tuple[WeightSpace, np.ndarray]:
    """A space and a parameter vector inside its bounds (log-uniform on the raw scale)."""
    space = draw(weight_spaces())
    lo, hi = space.bounds()
    if space.scale == "log10":
        theta = [draw(st.floats(float(a), float(b))) for a, b in zip(lo, hi, strict=True)]
    else:
        logs = [draw(st.floats(math.log10(a), math.log10(b))) for a, b in zip(lo, hi, strict=True)]
        theta = list(np.clip(10.0 ** np.array(logs), lo, hi))
    return space, np.array(theta)


def _assert_theta_close(space: WeightSpace, actual: np.ndarray, expected: np.ndarray) -> None:
    if space.scale == "log10":
        np.testing.assert_allclose(actual, expected, rtol=0.0, atol=THETA_LOG_TOL)
    else:
        np.testing.assert_allclose(actual, expected, rtol=THETA_RAW_RTOL, atol=0.0)


@_props(N_SPACE)
@given(case=space_and_theta())
def test_weight_space_theta_round_trip(case: tuple[WeightSpace, np.ndarray]) -> None:
    space, theta = case
    q, r = space.to_weights(theta)
    w = np.concatenate([q, r])
    assert np.all(w >= W_LO) and np.all(w <= W_HI)
    _assert_theta_close(space, space.from_weights(q, r), theta)


@_props(N_SPACE)
@given(space=weight_spaces(structures=("diag", "tied")), w=in_bound_weights(),
       scales=st.tuples(st.floats(-6.0, 6.0), st.floats(-6.0, 6.0)))
def test_weight_space_weights_round_trip(space: WeightSpace, w: np.ndarray, scales: tuple[float, float]) -> None:
    """Any weights survive "diag"; weights of the base's shape (``s_Q base_q``, ``s_R base_r``) survive "tied"."""
    if space.structure == "tied":
        # log10 of the two scales, inside the tied bounds
        lo, hi = WeightSpace(structure="tied", scale="log10", base_q=space.base_q, base_r=space.base_r).bounds()
        s = np.clip(np.array(scales), lo, hi)
        w = np.clip(10.0 ** s[[0] * wmap.N_Q + [1] * wmap.N_R] * np.array(space.base_q + space.base_r), W_LO, W_HI)
    theta = space.from_weights(w[: wmap.N_Q], w[wmap.N_Q :])
    np.testing.assert_allclose(np.concatenate(space.to_weights(theta)), w, rtol=THETA_RAW_RTOL, atol=0.0)


@_props(N_SPACE)
@given(space=weight_spaces(structures=("tied",)), w=in_bound_weights())
def test_tied_from_weights_is_the_least_squares_fit_in_log_space(space: WeightSpace, w: np.ndarray) -> None:
    """Weights of any shape: ``log10(base) + log10(scale)`` fits ``log10(w)`` in the least-squares
    sense, i.e. the log residuals of each group (Q, R) sum to zero."""
    theta = space.from_weights(w[: wmap.N_Q], w[wmap.N_Q :])
    log_scales = theta if space.scale == "log10" else np.log10(theta)
    group = np.array([0] * wmap.N_Q + [1] * wmap.N_R)
    residual = np.log10(w) - np.log10(np.array(space.base_q + space.base_r)) - log_scales[group]
    # Each residual: a few roundings of numbers of magnitude <= 12 (~ulp(16) = 3.6e-15 each), six
    # of them summed: 1e-13 is a few times that.
    for k in (0, 1):
        assert abs(float(np.sum(residual[group == k]))) <= 1e-13


@_props(N_SPACE)
@given(space=weight_spaces(), data=st.data())
def test_weight_space_projection_is_idempotent_and_inside(space: WeightSpace, data: st.DataObject) -> None:
    theta = data.draw(arrays(np.float64, space.dim, elements=st.floats(-1e12, 1e12)))
    lo, hi = space.bounds()
    p = space.project(theta)
    assert np.all(p >= lo) and np.all(p <= hi)
    np.testing.assert_array_equal(space.project(p), p)
    inside = (theta >= lo) & (theta <= hi)
    np.testing.assert_array_equal(p[inside], theta[inside])  # a point inside is left alone
    w = np.concatenate(space.to_weights(theta))  # any finite theta gives admissible weights
    assert np.all(w >= W_LO) and np.all(w <= W_HI)
    assert np.all(np.abs(space.to_action(theta)) <= 1.0)


# ================================================================== KPIs on synthetic logs
#: Commands [rad/s]: zero or at least 1e-6 in magnitude, so that the squared increments cannot
#: underflow to zero (an increment below ~1e-154 rad/s would; no controller commands that).
commands = st.one_of(st.just(0.0), st.floats(1e-6, 3.0), st.floats(-3.0, -1e-6))
#: TCP positions [m], within a few metres of the base.
positions = st.floats(-2.0, 2.0)


@st.composite
def repetition_logs(draw: st.DrawFn, max_steps: int = 6) -> RepetitionLog:
    """A log of 1..max_steps steps with finite arrays; the commands are either held at
    ``u_initial`` throughout, held but for one element, constant at another value, or arbitrary."""
    k = draw(st.integers(1, max_steps))
    u_initial = draw(arrays(np.float64, 6, elements=commands))
    mode = draw(st.sampled_from(["held", "held_but_one", "constant", "free"]))
    if mode == "free":
        u = draw(arrays(np.float64, (k, 6), elements=commands))
    elif mode == "constant":
        u = np.tile(draw(arrays(np.float64, 6, elements=commands)), (k, 1))
    else:
        u = np.tile(u_initial, (k, 1))
        if mode == "held_but_one":
            i, j = draw(st.integers(0, k - 1)), draw(st.integers(0, 5))
            u[i, j] = draw(commands.filter(lambda x: x != u_initial[j]))
    return RepetitionLog(
        t=0.008 * np.arange(k + 1),
        p_ref=draw(arrays(np.float64, (k + 1, 3), elements=positions)),
        p_meas=draw(arrays(np.float64, (k + 1, 3), elements=positions)),
        q_ref=np.zeros((k + 1, 6)),
        q=np.zeros((k + 1, 6)),
        qd=np.zeros((k + 1, 6)),
        u=u,
        u_initial=u_initial,
        tau=np.zeros((k, 6)),
        saturated=draw(arrays(np.bool_, k)),
        solve_time_s=draw(arrays(np.float64, k, elements=st.floats(0.0, 0.1))),
        solver_failed=draw(arrays(np.bool_, k)),
    )


def _replace(log: RepetitionLog, **arrays_by_name: np.ndarray) -> RepetitionLog:
    fields = log.as_dict()
    fields.update(arrays_by_name)
    return RepetitionLog(**fields)


@_props(N_LOGS)
@given(log=repetition_logs())
def test_mean_le_rmse_le_max_and_all_non_negative(log: RepetitionLog) -> None:
    kpi = compute_kpis(log)
    mean, rmse, worst = kpi["mean_error_mm"], kpi["rmse_mm"], kpi["max_error_mm"]
    assert min(mean, rmse, worst) >= 0.0
    slack = 4 * EPS * worst  # equal errors make the three equal up to rounding
    assert mean <= rmse + slack
    assert rmse <= worst + slack


@_props(N_LOGS)
@given(log=repetition_logs(), c=arrays(np.float64, 3, elements=st.floats(-10.0, 10.0)))
def test_kpis_invariant_under_a_common_translation(log: RepetitionLog, c: np.ndarray) -> None:
    kpi = compute_kpis(log)
    moved = compute_kpis(_replace(log, p_ref=log.p_ref + c, p_meas=log.p_meas + c))
    # Adding c rounds each coordinate by <= ulp(2 + |c|); the difference then moves by at most
    # two of those, the norm by sqrt(3) times that: 4 EPS (2 + |c|_max) m, in mm.
    tol_mm = 1e3 * 4 * EPS * (2.0 + float(np.max(np.abs(c))))
    for name in ("rmse_mm", "max_error_mm", "mean_error_mm"):
        assert moved[name] == pytest.approx(kpi[name], rel=8 * EPS, abs=tol_mm)
    for name in kpi.keys() - {"rmse_mm", "max_error_mm", "mean_error_mm"}:
        assert moved[name] == kpi[name]


@_props(N_LOGS)
@given(log=repetition_logs(), s=st.one_of(st.floats(1e-3, 1e3), st.floats(-1e3, -1e-3)))
def test_rmse_scales_linearly_with_the_error(log: RepetitionLog, s: float) -> None:
    # A zero reference makes the error the measured position itself (no rounding in the difference).
    at_origin = _replace(log, p_ref=np.zeros_like(log.p_ref))
    scaled = _replace(at_origin, p_meas=s * log.p_meas)
    kpi, kpi_s = compute_kpis(at_origin), compute_kpis(scaled)
    for name in ("rmse_mm", "max_error_mm", "mean_error_mm"):  # norm, square, mean, sqrt: a few ulps each
        assert kpi_s[name] == pytest.approx(abs(s) * kpi[name], rel=16 * EPS, abs=0.0)


@_props(N_LOGS)
@given(log=repetition_logs())
def test_rms_du_is_zero_iff_the_commands_hold_u_initial(log: RepetitionLog) -> None:
    kpi = compute_kpis(log)
    assert kpi["rms_du"] >= 0.0
    held = bool(np.all(log.u == log.u_initial[None, :]))
    assert (kpi["rms_du"] == 0.0) == held


@_props(N_LOGS)
@given(log=repetition_logs(max_steps=12))
def test_sat_ratio_is_the_fraction_of_saturated_steps(log: RepetitionLog) -> None:
    ratio = compute_kpis(log)["sat_ratio"]
    assert 0.0 <= ratio <= 1.0
    assert ratio == pytest.approx(np.count_nonzero(log.saturated) / log.u.shape[0], rel=2 * EPS)


kpi_values = st.floats(0.0, 1e6)
targets = st.builds(  # every target over the whole range it accepts
    KpiTargets, **{f.name: st.floats(*f.metadata["range"]) for f in dataclasses.fields(KpiTargets)}
)


@_props(N_CHEAP)
@given(
    tgt=targets,
    kpi=st.fixed_dictionaries(
        {"rmse_mm": kpi_values, "rms_du": kpi_values, "sat_ratio": st.floats(0.0, 1.0), "max_error_mm": kpi_values}
    ),
)
def test_error_vector_is_the_normalised_excess_and_targets_met_iff_e_le_0(
    tgt: KpiTargets, kpi: dict[str, float]
) -> None:
    e = error_vector(kpi, tgt)
    assert e.shape == (len(ERROR_NAMES),)
    names = {"e_rmse": "rmse_mm", "e_du": "rms_du", "e_sat": "sat_ratio", "e_max": "max_error_mm"}
    for i, e_name in enumerate(ERROR_NAMES):
        value, target = kpi[names[e_name]], getattr(tgt, names[e_name])
        assert e[i] == pytest.approx((value - target) / target, rel=2 * EPS, abs=0.0)
        assert (e[i] <= 0.0) == (value <= target)  # the sign of e is exact: no rounding flips it
    assert targets_met(e) == all(kpi[names[n]] <= getattr(tgt, names[n]) for n in ERROR_NAMES)
    assert targets_met(e) == bool(np.all(e <= 0.0))


@_props(N_CHEAP)
@given(
    e=arrays(np.float64, 4, elements=st.floats(-1e3, 1e3)),
    w=arrays(np.float64, 4, elements=st.floats(0.0, 1e3)),
)
def test_weighted_cost_is_non_negative_and_the_hand_formula(e: np.ndarray, w: np.ndarray) -> None:
    cost = weighted_cost(e, w)
    assert cost >= 0.0
    by_hand = math.fsum(float(wi) * float(ei) ** 2 for wi, ei in zip(w, e, strict=True))
    assert cost == pytest.approx(by_hand, rel=8 * EPS, abs=0.0)  # 4 products and 3 sums, each <= 1 ulp


# ================================================================== the closed-form IK
#: Pose agreement of FK(IK(T)) with T (entries of T: rotation <= 1, translation <= ~2 m).
FK_TOL = 1e-9
#: Joint agreement of the recovered solution with the drawn one, rad (generic draws only).
JOINT_TOL = 1e-9
#: Distance from the wrist (|sin q5|), elbow (|sin q3|) and shoulder (r - |d4|, m) singularities
#: below which a draw is not "generic". Near a singularity a branch's angles lose accuracy as
#: EPS / distance (q6 from atan2 of ~|sin q5|-sized numbers, q3 from acos near +-1, q1 from
#: sqrt(r^2 - d4^2)); 1e-3 keeps that below 1e-12 rad, far inside JOINT_TOL.
SINGULAR_MARGIN = 1e-3

_joint_angles = [st.floats(lo, hi) for lo, hi in zip(DEFAULT_Q_MIN, DEFAULT_Q_MAX, strict=True)]
joint_vectors = st.tuples(*_joint_angles).map(np.array)


def _angle_dist(a: np.ndarray, b: np.ndarray) -> float:
    """Largest joint-wise distance between two joint vectors modulo 2 pi."""
    return float(np.max(np.abs(np.remainder(np.asarray(a) - b + math.pi, TWO_PI) - math.pi)))


def _singularity_distances(q: np.ndarray) -> tuple[float, float, float]:
    """``(|sin q5|, |sin q3|, r - |d4|)`` of a configuration.

    The wrist is singular at ``sin q5 = 0`` (axes 2, 3, 4 and 6 parallel), the elbow at
    ``sin q3 = 0`` (arm stretched or folded) and the shoulder when the frame-5 origin lies on the
    cylinder ``r = |d4|`` about the base axis (``r`` its distance from that axis).
    """
    T = dh_forward(q)
    p5 = T[:3, 3] - UR10E_DH.d[5] * T[:3, 2]
    return abs(math.sin(q[4])), abs(math.sin(q[2])), math.hypot(p5[0], p5[1]) - abs(UR10E_DH.d[3])


def test_singularity_distances_vanish_at_the_singular_configurations() -> None:
    """The conditions used to filter generic draws do detect the three singularities."""
    generic = np.array([0.3, -1.2, 1.5, -0.8, 1.1, 0.4])
    assert min(_singularity_distances(generic)) > 0.1
    wrist, elbow = generic.copy(), generic.copy()
    wrist[4], elbow[2] = math.pi, 0.0
    assert _singularity_distances(wrist)[0] < 1e-15
    assert _singularity_distances(elbow)[1] == 0.0
    # Shoulder: choose q4 so that the frame-5 origin lies on the cylinder r = d4 (then r - d4 = 0
    # whatever q1, q5 and q6 are).
    a2, a3, d5 = UR10E_DH.a[1], UR10E_DH.a[2], UR10E_DH.d[4]
    q2, q3 = -2.0, 0.9
    s234 = -(a2 * math.cos(q2) + a3 * math.cos(q2 + q3)) / d5
    shoulder = np.array([0.7, q2, q3, math.asin(s234) - q2 - q3, 1.0, 0.3])
    assert abs(_singularity_distances(shoulder)[2]) < 1e-12


def _in_the_stretched_near_singular_wrist_corner(q: np.ndarray) -> bool:
    """Whether ``q`` has a nearly singular wrist (``|sin q5| < 1e-5``) AND a nearly stretched or
    folded elbow (``|sin q3| < 0.02``): there the IK may return no solution (see the xfail below;
    on 30000 random draws in and around this corner the empty ones were all stretched, with
    ``|sin q5| <= 6e-7`` and ``|sin q3| <= 0.006``).

    Why: just outside the singular band (``|sin q5| >= WRIST_SINGULAR_TOL = 1e-12``) q6 comes
    from ``atan2`` of ``|sin q5|``-sized numbers and is off by ~EPS / |sin q5| (up to 2e-4 rad);
    that moves the frame-4 origin in the arm's plane by ``d5`` times as much, which the elbow
    absorbs except when it is (nearly) stretched: ``cos q3`` then lands above ``1 + COS_TOL``, by up
    to ~1e-4, which is ``q3^2 / 2`` for ``q3 ~ 0.014``. The returned solutions stay exact.
    """
    wrist, elbow, _ = _singularity_distances(q)
    return wrist < 1e-5 and elbow < 0.02


#: Configurations that random draws rarely hit exactly: on the joint limits, wrist singular
#: (q5 = 0, pi), elbow stretched and folded (q3 = 0, pi).
EDGE_CONFIGURATIONS = (
    (0.0, 0.0, 3.0, TWO_PI, 1.0, 0.0),
    (-TWO_PI, -1.0, 2.0, 0.5, -TWO_PI + 1.0, TWO_PI),
    (0.3, -1.2, 1.5, -0.8, 0.0, 0.4),
    (0.3, -1.2, 1.5, -0.8, math.pi, 0.4),
    (0.3, -1.2, 0.0, -0.8, 1.1, 0.4),
    (0.3, -1.2, -math.pi, -0.8, 1.1, 0.4),
)


@_props(N_IK)
@example(q=np.array(EDGE_CONFIGURATIONS[0]))
@example(q=np.array(EDGE_CONFIGURATIONS[1]))
@example(q=np.array(EDGE_CONFIGURATIONS[2]))
@example(q=np.array(EDGE_CONFIGURATIONS[3]))
@example(q=np.array(EDGE_CONFIGURATIONS[4]))
@example(q=np.array(EDGE_CONFIGURATIONS[5]))
@given(q=joint_vectors)
def test_every_ik_solution_reproduces_the_pose(q: np.ndarray) -> None:
    """Any draw, singular ones included: the solutions are exact and inside the limits, and
    there is at least one outside the corner of :func:`_in_the_stretched_near_singular_wrist_corner`."""
    T = dh_forward(q)
    solutions = inverse_kinematics(T, q6_hint=float(q[5]))
    assert len(solutions) <= 8
    if not _in_the_stretched_near_singular_wrist_corner(q):
        assert solutions
    for sol in solutions:
        assert np.all(sol >= DEFAULT_Q_MIN) and np.all(sol <= DEFAULT_Q_MAX)
        assert np.max(np.abs(dh_forward(sol) - T)) <= FK_TOL


@pytest.mark.xfail(strict=True, reason="known limitation: stretched elbow + nearly singular wrist gives no solution")
def test_ik_solves_a_stretched_arm_with_a_nearly_singular_wrist() -> None:
    """Found by the property above: a reachable pose (FK of q inside the limits) without a solution.

    Remove the xfail marker when the IK picks q6 in the near-singular band so that the planar
    sub-chain stays reachable (q6 costs only ~|sin q5| |dq6| of orientation there).
    """
    q = np.array([0.0, 0.0, 0.0, -1.0, -1.201905948970931e-10, 0.0])
    assert _in_the_stretched_near_singular_wrist_corner(q)
    assert inverse_kinematics(dh_forward(q), q6_hint=0.0)


@_props(N_IK)
@example(q=np.array(EDGE_CONFIGURATIONS[0]))  # q4 on its limit 2 pi
@example(q=np.array(EDGE_CONFIGURATIONS[1]))  # q1 on -2 pi, q6 on 2 pi
@given(q=joint_vectors)
def test_ik_recovers_the_drawn_configuration_and_ik_closest_returns_it(q: np.ndarray) -> None:
    assume(min(_singularity_distances(q)) >= SINGULAR_MARGIN)
    T = dh_forward(q)
    solutions = inverse_kinematics(T)
    assert min(_angle_dist(sol, q) for sol in solutions) <= JOINT_TOL
    # With q as the hint the closest solution is q itself: its representative closest to q (no
    # 2 pi jump), which the default limits admit because q lies inside them.
    closest = ik_closest(T, q)
    assert closest is not None
    np.testing.assert_allclose(closest, q, rtol=0.0, atol=JOINT_TOL)


# ================================================================== the ILC law
@st.composite
def ilc_problems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(e, S, alpha, beta)``: n_e <= 5 errors, n_w <= 9 weights, alpha >= 0 and beta > 0 diagonal."""
    n_e, n_w = draw(st.integers(1, 5)), draw(st.integers(1, 9))
    e = draw(arrays(np.float64, n_e, elements=st.floats(-10.0, 10.0)))
    S = draw(arrays(np.float64, (n_e, n_w), elements=st.floats(-10.0, 10.0)))
    alpha = draw(arrays(np.float64, n_e, elements=st.floats(0.0, 10.0)))
    beta = draw(arrays(np.float64, n_w, elements=st.floats(1e-2, 10.0)))
    return e, S, alpha, beta


def _ilc_cost(dw: np.ndarray, e: np.ndarray, S: np.ndarray, alpha: np.ndarray, beta: np.ndarray) -> float:
    """``||e + S dW||_alpha^2 + ||dW||_beta^2`` (eq:ilc:cost)."""
    r = e + S @ dw
    return float(r @ (alpha * r) + dw @ (beta * dw))


@_props(N_ILC)
@given(problem=ilc_problems())
def test_norm_optimal_update_zeroes_the_gradient_of_its_cost(
    problem: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> None:
    e, S, alpha, beta = problem
    dw = norm_optimal_update(e, S, alpha, beta)
    grad = S.T @ (alpha * (e + S @ dw)) + beta * dw  # half the gradient of the cost
    H = S.T @ (alpha[:, None] * S) + np.diag(beta)
    # LU is backward stable: the residual of the solve is <= c n EPS (|H| |dW| + |g|) with c
    # small (<= 110 EPS of this scale seen on 5000 random draws).
    scale = np.linalg.norm(H, 2) * np.linalg.norm(dw) + np.linalg.norm(S.T @ (alpha * e))
    assert np.linalg.norm(grad) <= 1e3 * EPS * scale


@_props(N_ILC)
@given(problem=ilc_problems(), data=st.data())
def test_norm_optimal_update_is_no_worse_than_nearby_steps(
    problem: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], data: st.DataObject
) -> None:
    e, S, alpha, beta = problem
    dw = norm_optimal_update(e, S, alpha, beta)
    delta = data.draw(arrays(np.float64, dw.shape, elements=st.floats(-1.0, 1.0)))
    best = _ilc_cost(dw, e, S, alpha, beta)
    nearby = _ilc_cost(dw + delta, e, S, alpha, beta)
    # The cost is quadratic: nearby - best = delta^T H delta >= 0 up to rounding of the two costs.
    assert best <= nearby + 1e-12 * max(best, 1.0)


@st.composite
def secant_problems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """``(S, dw, de, previous_steps)`` with 0..n_w-1 earlier steps (possibly none)."""
    n_e, n_w = draw(st.integers(1, 5)), draw(st.integers(1, 9))
    entries = st.floats(-10.0, 10.0)
    S = draw(arrays(np.float64, (n_e, n_w), elements=entries))
    dw = draw(arrays(np.float64, n_w, elements=entries))
    de = draw(arrays(np.float64, n_e, elements=entries))
    k = draw(st.integers(0, n_w - 1))
    previous = draw(arrays(np.float64, (k, n_w), elements=entries)) if k else None
    return S, dw, de, previous


@_props(N_ILC)
@given(problem=secant_problems())
def test_secant_update_satisfies_the_secant_condition(
    problem: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None],
) -> None:
    S, dw, de, previous = problem
    assume(np.linalg.norm(dw) >= 1e-6)  # a meaningful step (dw^T dw must not underflow)
    S_new = secant_update(S, dw, de, previous)
    assert S_new.shape == S.shape
    # Rounding of S dw, of the rank-one term and of its product with dw: a few EPS of the sizes
    # (<= 5 EPS seen on 5000 random draws).
    scale = np.linalg.norm(S, 2) * np.linalg.norm(dw) + np.linalg.norm(de)
    assert np.linalg.norm(S_new @ dw - de) <= 1e2 * EPS * scale
    if previous is not None:
        # Projected Broyden: when dw has a part u orthogonal to the earlier steps p (|u| >= tol |dw|,
        # tol = 0.1), the correction r u^T / (u . dw) (r = de - S dw) is along u, so S_new p = S p.
        # In floats u . p is ~n EPS |u| |p| and u . dw = |u|^2 >= 0.01 |dw|^2: the change is
        # <= ~100 n EPS |r| |p| / |dw| (<= 70 EPS of the bound below seen on 5000 random draws).
        q, _ = np.linalg.qr(previous.T)
        if np.linalg.norm(dw - q @ (q.T @ dw)) >= 0.1 * np.linalg.norm(dw) * (1 + 1e-9):
            p_norm = np.linalg.norm(previous, axis=1)
            tol = 1e3 * EPS * p_norm * (np.linalg.norm(S, 2) + scale / np.linalg.norm(dw))
            assert np.all(np.linalg.norm(S_new @ previous.T - S @ previous.T, axis=0) <= tol)


@_props(N_SPACE)
@given(space=weight_spaces(structures=("ratio",)), data=st.data())
def test_ratio_space_moves_only_the_ratio_q_over_r(space: WeightSpace, data: st.DataObject) -> None:
    """``theta`` is log10 of the Q/R ratio relative to the base, split evenly; the base's shape is kept."""
    lo, hi = space.bounds()
    assert lo[0] <= 0.0 <= hi[0]  # the base itself is inside
    theta = np.array([data.draw(st.floats(float(lo[0]), float(hi[0])))])
    q, r = space.to_weights(theta)
    bq, br = np.array(space.base_q), np.array(space.base_r)
    np.testing.assert_allclose(np.log10(q / bq), theta[0] / 2, atol=THETA_LOG_TOL)
    np.testing.assert_allclose(np.log10(r / br), -theta[0] / 2, atol=THETA_LOG_TOL)
    np.testing.assert_allclose(space.from_weights(q, r), theta, atol=2 * THETA_LOG_TOL)
    assert np.all(np.concatenate([q, r]) >= W_LO) and np.all(np.concatenate([q, r]) <= W_HI)
