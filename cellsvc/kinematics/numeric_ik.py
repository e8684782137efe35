"""Numeric IK fallback: damped least squares (Levenberg-Marquardt style) from many
deterministic seeds, on the pinocchio model. INCOMPLETE by nature: it returns the distinct
solutions the seeds converge to, not a guarantee of all of them.

Seeds: a fixed low-discrepancy (Halton) sequence over the joint ranges, so the same inputs
always give the same outputs. Joints are clamped to their limits after each step.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from cellsvc.kinematics.filters import dedupe

if TYPE_CHECKING:
    from cellsvc.kinematics.robot import RobotModel

FloatArray = NDArray[np.float64]

DEFAULT_SEEDS = 32
MAX_ITER = 100
POS_TOL = 1e-10  # norm of the 6D log error (m / rad) at convergence
DAMPING = 1e-3
MAX_STEP = 0.5  # rad per iteration and joint: far seeds otherwise overshoot into limits
STALL_EVERY = 20  # give up if the error did not drop by 1 % over this many iterations
_PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37)


def halton(n: int, dim: int, skip: int = 1) -> FloatArray:
    """First ``n`` points of the Halton sequence in [0, 1)^dim (deterministic)."""
    out = np.empty((n, dim))
    for d in range(dim):
        b = _PRIMES[d % len(_PRIMES)]
        for i in range(n):
            k, f, x = i + skip, 1.0, 0.0
            while k > 0:
                f /= b
                x += f * (k % b)
                k //= b
            out[i, d] = x
    return out


def seeds_for(robot: RobotModel, n: int) -> FloatArray:
    lo, hi = robot.q_min, robot.q_max
    # Keep seeds off the limits: clamped joints slow DLS down.
    return lo + (hi - lo) * (0.05 + 0.9 * halton(n, robot.dof))


def dls_solve(robot: RobotModel, H: FloatArray, q0: FloatArray, max_iter: int = MAX_ITER,
              tol: float = POS_TOL, damping: float = DAMPING) -> tuple[FloatArray, bool]:
    """One damped-least-squares descent from q0 towards fk(q) = H; returns (q, converged)."""
    model, data, fid = robot.model, robot.data, robot.flange_frame_id
    target = pin.SE3(H)
    q = q0.copy()
    best = np.inf
    for it in range(max_iter):
        pin.framesForwardKinematics(model, data, q)
        dM = data.oMf[fid].actInv(target)
        err = pin.log6(dM).vector
        en = float(np.linalg.norm(err))
        if en < tol:
            return q, True
        # Give up on seeds that stall (stuck on a joint limit or in a local minimum).
        if it % STALL_EVERY == STALL_EVERY - 1:
            if en > 0.99 * best:
                return q, False
            best = en
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        J = pin.Jlog6(dM) @ J
        dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(6), err)
        big = np.abs(dq).max()
        if big > MAX_STEP:
            dq *= MAX_STEP / big
        q = np.clip(q + dq, robot.q_min, robot.q_max)
    pin.framesForwardKinematics(model, data, q)
    err = pin.log6(data.oMf[fid].actInv(target)).vector
    return q, bool(np.linalg.norm(err) < tol)


def numeric_ik(robot: RobotModel, H: FloatArray, n_seeds: int = DEFAULT_SEEDS,
               seeds: FloatArray | None = None) -> FloatArray:
    """Distinct converged solutions within limits from ``n_seeds`` Halton seeds, (k, dof)."""
    S = seeds_for(robot, n_seeds) if seeds is None else seeds
    found = []
    for q0 in S:
        q, ok = dls_solve(robot, H, q0)
        if ok and robot.within_limits(q):
            found.append(q)
    if not found:
        return np.zeros((0, robot.dof))
    return dedupe(np.array(found), 1e-6)


def numeric_ik_batch(robot: RobotModel, H: FloatArray,
                     n_seeds: int = DEFAULT_SEEDS) -> list[FloatArray]:
    S = seeds_for(robot, n_seeds)
    return [numeric_ik(robot, h, seeds=S) for h in H]
