"""The plant's servo law on arrays (ServoKernel) against the joint-by-joint law (servo_law), bit for bit."""

import math

import numpy as np
import pytest

from winding_env import robot
from winding_env.plant import PlantConfig, PybulletPlant, ServoKernel, servo_law
from winding_env.reference import TaskConfig, build_reference

LIMITS = robot.joint_limits()
TAU_MAX = LIMITS.tau_max.tolist()
QD_MAX = LIMITS.qd_max.tolist()
DT = PlantConfig().physics_dt


def _bits(values) -> list[bytes]:
    return [np.float64(v).tobytes() for v in values]


def _kernel_step(kernel: ServoKernel, u, qd, integral, gravity, kp, ki, viscous):
    """One physics step as the plant takes it: the kernel, then the integral kept or unwound."""
    kernel.u[:], kernel.qd[:], kernel.integral[:], kernel.gravity[:] = u, qd, integral, gravity
    kernel.kp[:], kernel.ki[:], kernel.viscous[:] = kp, ki, viscous
    kernel.evaluate()
    clipped, too_fast, raw_sum = kernel.flags.tolist()
    if not math.isfinite(raw_sum):  # the plant takes servo_law instead
        pass
    elif clipped:
        kernel.unwind()
    else:
        kernel.integral[:] = kernel.ii
    out = kernel.tau.tolist(), kernel.applied.tolist(), kernel.integral.tolist()
    return *out, bool(clipped), bool(too_fast), raw_sum


def _draw(rng, scale):
    """Inputs spanning unclipped and clipped torques, zero gravity (joints 1 and 6), signed zeros, exact limits."""
    u = rng.normal(0.0, scale, 6)
    qd = u + rng.normal(0.0, 0.3 * scale, 6)
    integral = rng.normal(0.0, 1e-3 * scale, 6)
    gravity = rng.normal(0.0, 60.0, 6) * np.array([0.0, 1, 1, 1, 1, 0.0])
    kp = rng.uniform(10.0, 300.0, 6)
    ki = 0.25 * 250.0 * kp
    viscous = rng.uniform(0.0, 3.0, 6) * rng.integers(0, 2, 6)
    if rng.random() < 0.2:  # a zero error of negative sign: a raw torque of -0.0 (kept by the law)
        j = rng.integers(6)
        u[j], qd[j], integral[j], gravity[j] = -0.0, 0.0, -0.0, -0.0
    return u, qd, integral, gravity, kp, ki, viscous


@pytest.mark.parametrize("scale", [0.01, 0.3, 3.0, 30.0])
def test_the_kernel_computes_the_bits_of_the_joint_by_joint_law(scale):
    rng = np.random.default_rng(int(100 * scale))
    kernel = ServoKernel(DT, TAU_MAX, QD_MAX)
    clipped_seen = negative_zeros = 0
    for _ in range(300):
        u, qd, integral, gravity, kp, ki, viscous = _draw(rng, scale)
        tau, applied, new_integral, clipped, too_fast, raw_sum = _kernel_step(kernel, u, qd, integral, gravity, kp,
                                                                              ki, viscous)
        assert math.isfinite(raw_sum)
        ref_tau, ref_integral, ref_clipped = servo_law(u.tolist(), qd.tolist(), integral.tolist(), gravity.tolist(),
                                                       kp.tolist(), ki.tolist(), TAU_MAX, DT)
        ref_applied = [t - b * v for t, b, v in zip(ref_tau, viscous.tolist(), qd.tolist(), strict=True)]
        assert _bits(tau) == _bits(ref_tau)
        negative_zeros += sum(np.signbit(t) and t == 0.0 for t in tau)
        assert _bits(new_integral) == _bits(ref_integral)
        assert _bits(applied) == _bits(ref_applied)
        assert clipped == ref_clipped
        assert too_fast == any(abs(v) >= m for v, m in zip(qd.tolist(), QD_MAX, strict=True))
        clipped_seen += clipped
    assert negative_zeros > 10  # a -0.0 torque stays -0.0
    if scale >= 3.0:
        assert clipped_seen > 50  # the anti-windup path was exercised


def test_a_torque_at_its_limit_is_not_clipped_and_the_law_clips_past_it():
    kernel = ServoKernel(DT, TAU_MAX, QD_MAX)
    zeros = np.zeros(6)
    gravity = np.array(TAU_MAX) * np.array([1, -1, 1, -1, 1, -1])
    tau, _, _, clipped, _, _ = _kernel_step(kernel, zeros, zeros, zeros, gravity, np.ones(6), np.ones(6), zeros)
    assert tau == gravity.tolist() and not clipped
    tau, _, _, clipped, _, _ = _kernel_step(kernel, zeros, zeros, zeros, 2 * gravity, np.ones(6), np.ones(6), zeros)
    assert tau == gravity.tolist() and clipped


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_input_is_flagged_for_the_reference_law(bad):
    kernel = ServoKernel(DT, TAU_MAX, QD_MAX)
    qd = np.zeros(6)
    qd[2] = bad
    *_, raw_sum = _kernel_step(kernel, np.zeros(6), qd, np.zeros(6), np.zeros(6), np.ones(6), np.ones(6), np.zeros(6))
    assert not math.isfinite(raw_sum)  # the plant then takes servo_law, which passes a NaN on


def test_a_nan_command_reaches_the_joints_as_a_nan_torque_counted_as_saturated():
    """The plant's fallback: as the joint-by-joint law, a NaN torque passes the clip and counts as clipped."""
    task = TaskConfig(layers=1)
    plant = PybulletPlant(PlantConfig(), np.array(task.tcp_offset))
    try:
        plant.reset(build_reference(task).q[0])
        step = plant.step(np.full(6, math.nan))
        assert step.saturated
        assert np.all(np.isnan(step.tau))
        assert not plant.state_is_finite()
    finally:
        plant.close()
