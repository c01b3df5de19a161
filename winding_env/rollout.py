"""One closed-loop repetition: the tracking NMPC driving the plant along the reference."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from winding_env.nmpc import TrackingNMPC
from winding_env.plant import PybulletPlant
from winding_env.reference import Reference
from winding_env.trajectory import RepetitionLog

FloatArray = NDArray[np.float64]


def horizon_reference(p: FloatArray, k: int, horizon: int) -> FloatArray:
    """Reference positions for the predicted samples ``k+1 .. k+N``, held at the last sample."""
    idx = np.minimum(np.arange(k + 1, k + 1 + horizon), p.shape[0] - 1)
    return p[idx]


def run_repetition(
    reference: Reference,
    controller: TrackingNMPC,
    plant: PybulletPlant,
    q_diag: FloatArray,
    r_diag: FloatArray,
    rng: np.random.Generator | None = None,
    joint_noise_std: float = 0.0,
) -> RepetitionLog:
    """Execute the whole reference once with the weights ``(diag Q, diag R)``.

    The robot starts at rest on the first reference sample; the controller's warm start and the
    servo state are reset, so a repetition depends only on the weights (and, with measurement
    noise, on ``rng``).

    Args:
        reference: The task reference (K samples, K - 1 control steps).
        controller: The tracking NMPC.
        plant: The simulated robot.
        q_diag: diag(Q), 3 values.
        r_diag: diag(R), 6 values.
        rng: Generator for the measurement noise (required when ``joint_noise_std > 0``).
        joint_noise_std: Standard deviation of the joint-position noise seen by the NMPC, rad.

    Returns:
        The repetition log.
    """
    if joint_noise_std > 0.0 and rng is None:
        raise ValueError("a random generator is needed when joint_noise_std > 0")
    controller.set_weights(q_diag, r_diag)
    controller.reset()
    plant.reset(reference.q[0])
    n_steps = reference.n_samples - 1
    horizon = controller.config.horizon
    nq = reference.q.shape[1]

    p_meas = np.empty((n_steps + 1, 3))
    q_log = np.empty((n_steps + 1, nq))
    qd_log = np.empty((n_steps + 1, nq))
    u_log = np.empty((n_steps, nq))
    tau_log = np.empty((n_steps, nq))
    saturated = np.zeros(n_steps, dtype=bool)
    solve_time = np.empty(n_steps)
    failed = np.zeros(n_steps, dtype=bool)

    # The reference padded with its last sample: rows k+1 .. k+N are horizon_reference(p, k, N).
    p_padded = np.concatenate([reference.p, np.repeat(reference.p[-1:], horizon, axis=0)])
    noisy = joint_noise_std > 0.0 and rng is not None
    u_initial = np.zeros(nq)
    u_prev = u_initial
    q, qd = plant.q, plant.qd
    p_meas[0], q_log[0], qd_log[0] = plant.tcp_position(), q, qd
    for k in range(n_steps):
        q_seen = q + rng.normal(0.0, joint_noise_std, nq) if noisy else q  # type: ignore[union-attr]
        result = controller.solve(q_seen, qd, u_prev, p_padded[k + 1 : k + 1 + horizon])
        step = plant.step(result.u)
        q, qd = step.q, step.qd
        u_log[k], tau_log[k] = result.u, step.tau
        saturated[k], solve_time[k], failed[k] = step.saturated, result.solve_time_s, result.failed
        p_meas[k + 1], q_log[k + 1], qd_log[k + 1] = plant.tcp_position(), q, qd
        u_prev = result.u

    return RepetitionLog(
        t=np.array(reference.t), p_ref=np.array(reference.p), p_meas=p_meas, q_ref=np.array(reference.q),
        q=q_log, qd=qd_log, u=u_log, u_initial=u_initial, tau=tau_log, saturated=saturated,
        solve_time_s=solve_time, solver_failed=failed,
    )
