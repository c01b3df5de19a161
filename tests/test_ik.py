"""Tests of the closed-form UR10e inverse kinematics (``winding_env.robot.ik``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from winding_env.robot.dh import UR10E_DH, DHParameters, dh_forward, dh_from_urdf
from winding_env.robot.ik import (
    DEFAULT_Q_MAX,
    DEFAULT_Q_MIN,
    ik_closest,
    inverse_kinematics,
    select_ik_solution,
)

FK_TOL = 1e-9
TWO_PI = 2.0 * math.pi
D4 = UR10E_DH.d[3]
D6 = UR10E_DH.d[5]
SHOULDER = np.array([0.0, 0.0, UR10E_DH.d[0]])


def _angle_dist(a: np.ndarray, b: np.ndarray) -> float:
    """Largest joint-wise distance between two joint vectors modulo 2 pi."""
    return float(np.max(np.abs(np.remainder(np.asarray(a) - b + math.pi, TWO_PI) - math.pi)))


def _wrist_centre(T: np.ndarray) -> np.ndarray:
    """Origin of DH frame 5 for a flange pose."""
    return T[:3, 3] - D6 * T[:3, 2]


def _random_generic_configurations(n: int, seed: int = 1234) -> list[np.ndarray]:
    """Random joint vectors inside the default limits, away from wrist and shoulder singularity."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array(DEFAULT_Q_MIN), np.array(DEFAULT_Q_MAX)
    out: list[np.ndarray] = []
    while len(out) < n:
        q = rng.uniform(lo, hi)
        if abs(math.sin(q[4])) <= 0.05:
            continue
        p5 = _wrist_centre(dh_forward(q))
        if math.hypot(p5[0], p5[1]) - D4 < 0.02:  # shoulder singularity at r = d4
            continue
        out.append(q)
    return out


def _rot_z(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_dh_forward_known_home_pose() -> None:
    # At q = 0 the UR arm is stretched horizontally along -x; the flange looks along -y.
    T = dh_forward(np.zeros(6))
    a, d = UR10E_DH.a, UR10E_DH.d
    expected_p = [a[1] + a[2], -(d[3] + d[5]), d[0] - d[4]]
    np.testing.assert_allclose(T[:3, 3], expected_p, atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(T[3], [0.0, 0.0, 0.0, 1.0])


def test_random_poses_round_trip() -> None:
    configurations = _random_generic_configurations(300)
    n_core = 0
    for q in configurations:
        T = dh_forward(q)
        solutions = inverse_kinematics(T)
        assert solutions, f"no solution for reachable q={q}"
        for sol in solutions:
            assert sol.shape == (6,)
            assert np.all(np.isfinite(sol))
            assert np.all(sol >= np.array(DEFAULT_Q_MIN)) and np.all(sol <= np.array(DEFAULT_Q_MAX))
            assert np.max(np.abs(dh_forward(sol) - T)) <= FK_TOL
        assert min(_angle_dist(sol, q) for sol in solutions) < 1e-7, f"q={q} not recovered"
        # No duplicates.
        for i in range(len(solutions)):
            for j in range(i):
                assert _angle_dist(solutions[i], solutions[j]) > 1e-9
        # Generic pose in the core of the workspace: every branch (shoulder, wrist, elbow) is
        # reachable, so all 8 solutions exist.
        p5 = _wrist_centre(T)
        dist = float(np.linalg.norm(p5 - SHOULDER))
        if math.hypot(p5[0], p5[1]) > 0.3 and 0.45 < dist < 0.85:
            n_core += 1
            assert len(solutions) == 8, f"expected 8 solutions for generic q={q}"
    assert n_core >= 40


def test_solutions_are_wrapped_to_minus_pi_pi() -> None:
    q = np.array([5.0, -5.5, 1.0, 4.0, -4.5, 6.0])  # representatives outside (-pi, pi]
    solutions = inverse_kinematics(dh_forward(q))
    for sol in solutions:
        assert np.all(sol > -math.pi) and np.all(sol <= math.pi)
    wrapped = np.remainder(q + math.pi, TWO_PI) - math.pi
    assert min(np.max(np.abs(sol - wrapped)) for sol in solutions) < 1e-9


def test_custom_limits_shift_and_drop_solutions() -> None:
    q = np.array([0.3, -1.2, 1.5, -0.8, 1.1, 0.4])
    T = dh_forward(q)
    q_min = np.array([1.0, -TWO_PI, -math.pi, -TWO_PI, -TWO_PI, -TWO_PI])
    q_max = np.array([2.0 * math.pi + 0.5, TWO_PI, math.pi, TWO_PI, TWO_PI, TWO_PI])
    solutions = inverse_kinematics(T, q_min=q_min, q_max=q_max)
    assert solutions
    for sol in solutions:
        assert np.all(sol >= q_min) and np.all(sol <= q_max)
        assert np.max(np.abs(dh_forward(sol) - T)) <= FK_TOL
    # q1 = 0.3 has its only admissible representative at 0.3 + 2 pi.
    assert any(abs(sol[0] - (0.3 + TWO_PI)) < 1e-9 for sol in solutions)
    # Elbow-down branches only: q3 in [0, pi] drops every q3 < 0 solution.
    elbow_down = inverse_kinematics(T, q_min=[-TWO_PI, -TWO_PI, 0.0, -TWO_PI, -TWO_PI, -TWO_PI])
    full = inverse_kinematics(T)
    assert 0 < len(elbow_down) < len(full)
    assert all(sol[2] >= 0.0 for sol in elbow_down)


@pytest.mark.parametrize("offset", [np.array([3.0, 0.0, 0.0]), np.array([0.0, 2.0, 2.5])])
def test_unreachable_pose_returns_empty(offset: np.ndarray) -> None:
    T = dh_forward(np.array([0.3, -1.2, 1.5, -0.8, 1.1, 0.4]))
    T[:3, 3] += offset
    solutions = inverse_kinematics(T)
    assert solutions == []
    assert ik_closest(T, np.zeros(6)) is None


def test_pose_inside_shoulder_cylinder_is_unreachable() -> None:
    # Frame-5 origin on the base axis: r = 0 < d4, no solution (and no NaN, no exception).
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.6 + D6]
    assert inverse_kinematics(T) == []


def test_shoulder_singular_pose_merges_branches() -> None:
    # Choose q4 so that the frame-5 origin lies exactly on the cylinder r = d4.
    a2, a3, d5 = UR10E_DH.a[1], UR10E_DH.a[2], UR10E_DH.d[4]
    q2, q3 = -2.0, 0.9
    s234 = -(a2 * math.cos(q2) + a3 * math.cos(q2 + q3)) / d5
    q = np.array([0.7, q2, q3, math.asin(s234) - q2 - q3, 1.0, 0.3])
    T = dh_forward(q)
    p5 = _wrist_centre(T)
    assert abs(math.hypot(p5[0], p5[1]) - D4) < 1e-12
    solutions = inverse_kinematics(T)
    assert len(solutions) == 4  # the two shoulder branches coincide
    for sol in solutions:
        assert np.all(np.isfinite(sol))
        assert np.max(np.abs(dh_forward(sol) - T)) <= FK_TOL
    assert min(_angle_dist(sol, q) for sol in solutions) < 1e-6


@pytest.mark.parametrize("q5", [0.0, math.pi, 1e-13])
def test_wrist_singular_pose(q5: float) -> None:
    q = np.array([0.4, -1.1, 1.3, -0.7, q5, 0.9])
    T = dh_forward(q)
    solutions = inverse_kinematics(T)
    assert solutions
    for sol in solutions:
        assert np.all(np.isfinite(sol))
        assert np.max(np.abs(dh_forward(sol) - T)) <= FK_TOL
    # The singular shoulder branch uses q6 = q6_hint (0 by default) ...
    assert any(abs(sol[5]) < 1e-12 and abs(math.sin(sol[4])) < 1e-9 for sol in solutions)
    # ... so with q6_hint = q6 the original configuration is recovered.
    hinted = inverse_kinematics(T, q6_hint=q[5])
    assert min(_angle_dist(sol, q) for sol in hinted) < 1e-9
    closest = ik_closest(T, q)  # q6_hint defaults to q_ref[5]
    assert closest is not None
    assert _angle_dist(closest, q) < 1e-9


def test_near_singular_wrist_still_exact() -> None:
    for q5 in (1e-7, -1e-9, math.pi - 1e-8):
        q = np.array([-0.4, -1.9, -1.3, 0.7, q5, -2.0])
        T = dh_forward(q)
        solutions = inverse_kinematics(T)
        assert solutions
        for sol in solutions:
            assert np.max(np.abs(dh_forward(sol) - T)) <= FK_TOL


def test_other_ur_arm_parameters() -> None:
    ur5 = DHParameters(
        a=(0.0, -0.425, -0.39225, 0.0, 0.0, 0.0),
        d=(0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823),
        alpha=(math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0),
    )
    q = np.array([1.1, -0.9, 1.4, -2.2, -0.6, 2.5])
    T = dh_forward(q, ur5)
    solutions = inverse_kinematics(T, dh=ur5)
    assert len(solutions) == 8
    for sol in solutions:
        assert np.max(np.abs(dh_forward(sol, ur5) - T)) <= FK_TOL
    assert min(_angle_dist(sol, q) for sol in solutions) < 1e-9
    # The UR10e numbers do not reproduce the UR5 pose.
    assert all(np.max(np.abs(dh_forward(sol) - T)) > 1e-3 for sol in solutions)


def test_non_ur_structure_rejected() -> None:
    bad = DHParameters(a=(0.1, -0.6, -0.5, 0.0, 0.0, 0.0), d=UR10E_DH.d, alpha=UR10E_DH.alpha)
    with pytest.raises(ValueError, match="a1"):
        inverse_kinematics(np.eye(4), dh=bad)
    with pytest.raises(ValueError, match="6 values"):
        DHParameters(a=(0.0,) * 5, d=UR10E_DH.d, alpha=UR10E_DH.alpha)


def test_select_ik_solution_hand_made() -> None:
    q_ref = np.array([0.1, -1.0, 1.0, 0.0, 0.5, 0.0])
    near = np.array([0.2, -1.1, 1.1, 0.1, 0.6, 0.1])
    far = np.array([2.0, -2.0, 2.0, 1.0, 1.5, 1.0])
    flipped_wrist = np.array([0.1, -1.0, 1.0, 0.0, -0.5, math.pi])
    chosen = select_ik_solution([far, near, flipped_wrist], q_ref)
    assert chosen is not None
    np.testing.assert_allclose(chosen, near)
    # Weights decide: a large error on the wrist only is cheaper than a small one on the base.
    base_off = q_ref + np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    wrist_off = q_ref + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.6])
    chosen = select_ik_solution([base_off, wrist_off], q_ref, weights=[100, 1, 1, 1, 1, 1])
    np.testing.assert_allclose(chosen, wrist_off)
    chosen = select_ik_solution([base_off, wrist_off], q_ref, weights=[1, 1, 1, 1, 1, 100])
    np.testing.assert_allclose(chosen, base_off)


def test_select_ik_solution_picks_representative_closest_to_reference() -> None:
    q_ref = np.array([3.0, 0.0, 0.0, -3.0, 0.0, 6.0])
    sol = np.array([-3.0, 0.0, 0.0, 3.0, 0.0, 0.0])  # same as [2 pi - 3, 0, 0, 3 - 2 pi, 0, 2 pi]
    chosen = select_ik_solution([sol], q_ref)
    assert chosen is not None
    np.testing.assert_allclose(chosen, [TWO_PI - 3.0, 0.0, 0.0, 3.0 - TWO_PI, 0.0, TWO_PI])
    # With q6 limited to [-2 pi, 5], the representative 2 pi is not allowed: 0 is used instead.
    q_max = np.array([TWO_PI, TWO_PI, math.pi, TWO_PI, TWO_PI, 5.0])
    chosen = select_ik_solution([sol], q_ref, q_max=q_max)
    assert chosen is not None
    assert chosen[5] == pytest.approx(0.0)


def test_select_ik_solution_respects_limits() -> None:
    q_ref = np.zeros(6)
    inside = np.array([0.5, -0.5, 0.5, -0.5, 0.5, -0.5])
    outside = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # identical to q_ref but q1 not allowed
    q_min = np.array([0.2, -TWO_PI, -math.pi, -TWO_PI, -TWO_PI, -TWO_PI])
    q_max = np.array([1.0, TWO_PI, math.pi, TWO_PI, TWO_PI, TWO_PI])
    chosen = select_ik_solution([outside, inside], q_ref, q_min=q_min, q_max=q_max)
    assert chosen is not None
    np.testing.assert_allclose(chosen, inside)
    assert select_ik_solution([outside], q_ref, q_min=q_min, q_max=q_max) is None
    # The elbow has no 2 pi-representative inside (-pi, pi] other than itself.
    assert select_ik_solution([np.array([0.0, 0.0, 3.5, 0.0, 0.0, 0.0])], q_ref) is not None
    narrow_max = np.array([TWO_PI, TWO_PI, 2.0, TWO_PI, TWO_PI, TWO_PI])
    assert (
        select_ik_solution([np.array([0.0, 0.0, 2.5, 0.0, 0.0, 0.0])], q_ref, q_max=narrow_max)
        is None
    )


def test_select_ik_solution_empty_and_bad_input() -> None:
    assert select_ik_solution([], np.zeros(6)) is None
    with pytest.raises(ValueError):
        select_ik_solution([np.zeros(6)], np.zeros(5))
    with pytest.raises(ValueError):
        select_ik_solution([np.zeros(6)], np.zeros(6), weights=[-1, 1, 1, 1, 1, 1])


def test_ik_closest_tracks_reference_along_a_path() -> None:
    q0 = np.array([0.3, -1.2, 1.5, -0.8, 1.1, 0.4])
    q_prev = q0.copy()
    for k in range(1, 50):
        q_true = q0 + 0.01 * k * np.array([1.0, 0.5, -0.5, 1.0, -1.0, 2.0])
        q = ik_closest(dh_forward(q_true), q_prev)
        assert q is not None
        assert np.max(np.abs(q - q_true)) < 1e-9  # continuous branch, no 2 pi jumps
        q_prev = q


@pytest.mark.parametrize(
    "bad",
    [
        np.eye(3),
        np.eye(4)[:3],
        np.full((4, 4), np.nan),
        np.diag([1.0, 1.0, 1.0 + 1e-4, 1.0]),
        np.diag([1.0, 1.0, -1.0, 1.0]),
        np.array(
            [[1.0, 0.1, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
        ),
        np.array(
            [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.5, 0.0, 1.0]]
        ),
    ],
)
def test_bad_pose_raises(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        inverse_kinematics(bad)


def test_nan_and_inf_translation_raise() -> None:
    T = dh_forward(np.zeros(6))
    for value in (np.nan, np.inf):
        bad = T.copy()
        bad[1, 3] = value
        with pytest.raises(ValueError, match="non-finite"):
            inverse_kinematics(bad)


def test_slightly_perturbed_rotation_accepted() -> None:
    T = dh_forward(np.array([0.3, -1.2, 1.5, -0.8, 1.1, 0.4]))
    T[:3, :3] = T[:3, :3] @ (_rot_z(1e-3) + 1e-8)  # off-orthonormal by ~1e-8 < 1e-6
    assert inverse_kinematics(T)


def test_dh_forward_matches_pinocchio_model() -> None:
    from winding_env.robot import flange_pose

    rng = np.random.default_rng(7)
    for _ in range(50):
        q = rng.uniform(np.array(DEFAULT_Q_MIN), np.array(DEFAULT_Q_MAX))
        pose = flange_pose(q)
        pose = getattr(pose, "homogeneous", pose)  # accept a pinocchio.SE3 as well
        np.testing.assert_allclose(np.asarray(pose, dtype=float), dh_forward(q), atol=1e-9)


def test_ik_is_public_in_the_robot_package():
    import winding_env.robot as robot_pkg
    from winding_env.robot import ik

    assert robot_pkg.inverse_kinematics is ik.inverse_kinematics
    assert robot_pkg.select_ik_solution is ik.select_ik_solution


def test_dh_table_read_from_the_urdf_is_urs_published_one():
    """The IK's numbers come from the URDF and equal UR's published UR10e table."""
    published = {
        "a": (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0),
        "d": (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655),
        "alpha": (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0),
    }
    for name, values in published.items():
        np.testing.assert_allclose(getattr(UR10E_DH, name), values, atol=1e-12)
    assert dh_from_urdf() == UR10E_DH


def test_dh_from_urdf_rejects_a_chain_not_in_dh_form(tmp_path):
    from winding_env.robot import URDF_PATH

    original = '<origin xyz="0 0 0.1807" rpy="0 0 0"/>'
    assert original in URDF_PATH.read_text()
    text = URDF_PATH.read_text().replace(original, '<origin xyz="0 0 0.1807" rpy="0 0.3 0"/>')
    bad = tmp_path / "bad.urdf"
    bad.write_text(text)
    with pytest.raises(ValueError, match="DH form"):
        dh_from_urdf(bad)
