"""KPIs and the error vector on hand-made logs."""

import numpy as np
import pytest

from winding_env.kpi import (
    ERROR_NAMES,
    WINDING_ERROR_NAMES,
    KpiTargets,
    WindingTargets,
    abort_error_vector,
    compute_kpis,
    error_names,
    error_upper_bounds,
    error_vector,
    targets_met,
    weighted_cost,
)
from winding_env.trajectory import RepetitionLog


def make_log(err_mm, u, saturated=None, failed=None, solve_ms=None):
    n = len(u)
    err = np.asarray(err_mm, dtype=float) * 1e-3
    p_ref = np.zeros((n + 1, 3))
    p_meas = p_ref.copy()
    p_meas[:, 0] = err
    return RepetitionLog(
        t=np.arange(n + 1) * 0.008, p_ref=p_ref, p_meas=p_meas, q_ref=np.zeros((n + 1, 6)),
        q=np.zeros((n + 1, 6)), qd=np.zeros((n + 1, 6)), u=np.asarray(u, dtype=float),
        u_initial=np.zeros(6), tau=np.zeros((n, 6)),
        saturated=np.zeros(n, bool) if saturated is None else np.asarray(saturated),
        solve_time_s=np.full(n, 1e-3) if solve_ms is None else np.asarray(solve_ms) * 1e-3,
        solver_failed=np.zeros(n, bool) if failed is None else np.asarray(failed),
    )


def test_tracking_errors_by_hand():
    u = np.zeros((3, 6))
    kpi = compute_kpis(make_log([0.0, 3.0, 4.0, 0.0], u))
    assert kpi["rmse_mm"] == pytest.approx(np.sqrt((9 + 16) / 4))
    assert kpi["max_error_mm"] == pytest.approx(4.0)
    assert kpi["mean_error_mm"] == pytest.approx(7.0 / 4)


def test_control_increments_effort_saturation_and_solver_stats():
    u = np.zeros((4, 6))
    u[0, 0] = 0.1  # increment 0.1 from rest
    u[1, 0] = 0.1  # no increment
    u[2, 0] = -0.1  # increment -0.2
    kpi = compute_kpis(
        make_log([0.0] * 5, u, saturated=[0, 1, 0, 0], failed=[0, 0, 1, 1], solve_ms=[1.0, 2.0, 3.0, 10.0])
    )
    # increments over 4 steps x 6 joints: 0.1, 0, -0.2, 0.1 on joint 0
    assert kpi["rms_du"] == pytest.approx(np.sqrt((0.01 + 0.04 + 0.01) / 24))
    assert kpi["control_effort"] == pytest.approx(0.3)
    assert kpi["sat_ratio"] == pytest.approx(0.25)
    assert kpi["solver_failures"] == 2
    assert kpi["solve_time_ms_mean"] == pytest.approx(4.0)
    assert kpi["solve_time_ms_max"] == pytest.approx(10.0)
    assert kpi["solve_time_ms_median"] == pytest.approx(2.5)
    assert 3.0 < kpi["solve_time_ms_p99"] <= 10.0
    assert kpi["n_steps"] == 4


def test_error_vector_is_signed_and_normalised():
    targets = KpiTargets(rmse_mm=1.0, rms_du=0.025, sat_ratio=0.01, max_error_mm=2.0)
    kpi = {"rmse_mm": 2.0, "rms_du": 0.0125, "sat_ratio": 0.0, "max_error_mm": 2.0}
    e = error_vector(kpi, targets)
    np.testing.assert_allclose(e, [1.0, -0.5, -1.0, 0.0])
    assert not targets_met(e)
    assert targets_met(np.array([-0.1, -0.5, -1.0, 0.0]))
    assert weighted_cost(e, np.array([1.0, 2.0, 0.0, 1.0])) == pytest.approx(1.0 + 0.5)


def test_targets_must_be_positive():
    with pytest.raises(ValueError, match="sat_ratio"):
        KpiTargets(sat_ratio=0.0)


def test_log_shapes_are_checked():
    with pytest.raises(ValueError, match="p_meas"):
        RepetitionLog(
            t=np.zeros(3), p_ref=np.zeros((3, 3)), p_meas=np.zeros((2, 3)), q_ref=np.zeros((3, 6)),
            q=np.zeros((3, 6)), qd=np.zeros((3, 6)), u=np.zeros((2, 6)), u_initial=np.zeros(6),
            tau=np.zeros((2, 6)), saturated=np.zeros(2, bool), solve_time_s=np.zeros(2),
            solver_failed=np.zeros(2, bool),
        )


def test_the_winding_components_follow_the_four_and_are_named_after_them():
    kpi = {"rmse_mm": 2.0, "rms_du": 0.0125, "sat_ratio": 0.0, "max_error_mm": 2.0,
           "tilt_max_deg": 30.0, "alignment_rms_deg": 6.0}
    e = error_vector(kpi, KpiTargets(), WindingTargets(tilt_max_deg=15.0, alignment_rms_deg=12.0))
    np.testing.assert_allclose(e, [1.0, -0.5, -1.0, 0.0, 1.0, -0.5])
    assert error_names(True) == ERROR_NAMES + WINDING_ERROR_NAMES == ("e_rmse", "e_du", "e_sat", "e_max",
                                                                      "e_tilt", "e_align")
    assert error_names() == ERROR_NAMES and len(error_vector(kpi, KpiTargets())) == 4


def test_upper_bounds_and_the_abort_vector_by_hand():
    high = error_upper_bounds(KpiTargets(), qd_max=2.0)  # distances below 4 m, increments below 2 * 2 rad/s
    np.testing.assert_allclose(high, [3999.0, (4.0 - 0.025) / 0.025, 99.0, 1999.0])
    wide = error_upper_bounds(KpiTargets(), 2.0, WindingTargets(tilt_max_deg=15.0, alignment_rms_deg=12.0))
    np.testing.assert_allclose(wide, [*high, 11.0, 14.0])  # angles below 180 degrees
    aborted = abort_error_vector(wide, 500.0, KpiTargets())  # rmse and max at the bound, the rest at their maxima
    np.testing.assert_allclose(aborted, [499.0, high[1], 99.0, 249.0, 11.0, 14.0])
    assert wide[0] == 3999.0  # the bounds it started from are left as they were
