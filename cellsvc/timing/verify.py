"""Verification of a TimedTrajectory against joint limits, run on every result.

Two independent checks:
1. exact: between knots the trajectory is the cubic Hermite spline through (t, q, qd), so
   per interval the acceleration is linear (extremes at the interval ends) and the velocity
   quadratic (extremes at the ends or at the vertex). This bounds |qd| and |qdd| over the
   whole continuous trajectory, not only at samples.
2. sampled: evaluate positions at a fine cycle (default 1 ms) and take finite differences, as
   a controller would see them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cellsvc.errors import Infeasible
from cellsvc.timing.trajectory import TimedTrajectory


def hermite_extrema(t: np.ndarray, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray,
                                                                              np.ndarray]:
    """Per-interval max |velocity| and max |acceleration| of the Hermite spline, (M-1, dof)."""
    if len(t) < 2:
        z = np.zeros((0, q.shape[1]))
        return z, z
    h = np.diff(t)[:, None]
    p0, p1 = q[:-1], q[1:]
    m0, m1 = qd[:-1] * h, qd[1:] * h
    dp = p1 - p0
    a_start = (6 * dp - 4 * m0 - 2 * m1) / (h * h)
    a_end = (-6 * dp + 2 * m0 + 4 * m1) / (h * h)
    amax = np.maximum(np.abs(a_start), np.abs(a_end))
    # qd(s) h = A s^2 + B s + C on s in [0, 1]
    A = -6 * dp + 3 * m0 + 3 * m1
    B = 6 * dp - 4 * m0 - 2 * m1
    C = m0
    with np.errstate(divide="ignore", invalid="ignore"):
        s_star = np.where(np.abs(A) > 1e-300, -B / (2 * A), -1.0)
    inside = (s_star > 0) & (s_star < 1)
    v_star = np.where(inside, np.abs(A * s_star**2 + B * s_star + C) / h, 0.0)
    vmax = np.maximum(np.maximum(np.abs(qd[:-1]), np.abs(qd[1:])), v_star)
    return vmax, amax


def verify_trajectory(traj: TimedTrajectory, v_max: np.ndarray, a_max: np.ndarray,
                      tol: float = 0.01, *, q_min: np.ndarray | None = None,
                      q_max: np.ndarray | None = None, q_tol: float = 1e-6,
                      dt: float = 0.001, raise_on_violation: bool = True) -> dict[str, Any]:
    """Check |qd| <= (1+tol) v_max and |qdd| <= (1+tol) a_max for every joint, everywhere.

    Optionally checks q_min - q_tol <= q <= q_max + q_tol at the knots.
    The sampled check uses ``dt`` (at most 200 000 samples).
    Returns a report dict; raises ``Infeasible`` (constraint, joint, time, value, limit) on a
    violation unless ``raise_on_violation`` is False (then ``ok`` is False in the report).
    """
    v_max = np.asarray(v_max, dtype=float)
    a_max = np.asarray(a_max, dtype=float)
    t, q, qd = traj.t, traj.q, traj.qd
    dof = traj.dof
    if v_max.shape != (dof,) or a_max.shape != (dof,):
        raise ValueError(f"limits must have shape ({dof},)")
    finite = bool(np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(t)))
    violations: list[dict[str, Any]] = []
    if not finite:
        violations.append({"constraint": "finite", "joint": None, "t": None, "value": None,
                           "limit": None})
        v_ratio = np.full(dof, np.inf)
        a_ratio = np.full(dof, np.inf)
    else:
        vmax_i, amax_i = hermite_extrema(t, q, qd)
        v_ratio = (np.max(np.abs(qd), axis=0) if len(t) else np.zeros(dof)) / v_max
        a_ratio = np.zeros(dof)
        if len(vmax_i):
            v_ratio = np.maximum(v_ratio, vmax_i.max(axis=0) / v_max)
            a_ratio = amax_i.max(axis=0) / a_max
        # sampled check (finite differences of positions at dt)
        fd_v = np.zeros(dof)
        fd_a = np.zeros(dof)
        dt = max(dt, traj.duration / 200_000)
        if traj.duration > 2 * dt:
            n = int(np.floor(traj.duration / dt)) + 1
            ts = t[0] + dt * np.arange(n)
            qs, _, _ = traj.evaluate(ts)
            vel = np.diff(qs, axis=0) / dt
            acc = np.diff(qs, 2, axis=0) / (dt * dt)
            fd_v = np.max(np.abs(vel), axis=0) / v_max
            fd_a = np.max(np.abs(acc), axis=0) / a_max
        for name, ratio, lim, ex in (("joint_velocity", v_ratio, v_max, "v"),
                                     ("joint_acceleration", a_ratio, a_max, "a"),
                                     ("joint_velocity_sampled", fd_v, v_max, "v"),
                                     ("joint_acceleration_sampled", fd_a, a_max, "a")):
            bad = np.nonzero(ratio > 1.0 + tol)[0]
            for j in bad:
                tj = None
                if ex == "v" and len(vmax_i):
                    tj = float(t[int(np.argmax(vmax_i[:, j]))])
                elif ex == "a" and len(amax_i):
                    tj = float(t[int(np.argmax(amax_i[:, j]))])
                violations.append({"constraint": name, "joint": int(j), "t": tj,
                                   "value": float(ratio[j] * lim[j]), "limit": float(lim[j])})
        if q_min is not None and q_max is not None:
            lo = np.asarray(q_min, float) - q_tol
            hi = np.asarray(q_max, float) + q_tol
            for j in range(dof):
                k_lo, k_hi = int(np.argmin(q[:, j])), int(np.argmax(q[:, j]))
                if q[k_lo, j] < lo[j]:
                    violations.append({"constraint": "joint_position", "joint": j,
                                       "t": float(t[k_lo]), "value": float(q[k_lo, j]),
                                       "limit": float(lo[j])})
                if q[k_hi, j] > hi[j]:
                    violations.append({"constraint": "joint_position", "joint": j,
                                       "t": float(t[k_hi]), "value": float(q[k_hi, j]),
                                       "limit": float(hi[j])})
    report: dict[str, Any] = {
        "ok": not violations,
        "tol": tol,
        "velocity_ratio": [float(x) for x in v_ratio],
        "acceleration_ratio": [float(x) for x in a_ratio],
        "violations": violations,
    }
    if violations and raise_on_violation:
        v = violations[0]
        # axes as the controller names them (A1..An, 1-based), with the unit and direction
        unit = {"joint_position": "rad", "velocity": "rad/s",
                "acceleration": "rad/s^2"}.get(v["constraint"], "")
        rel = "<" if v["constraint"] == "joint_position" and v["value"] < v["limit"] else ">"
        raise Infeasible(
            f"trajectory violates {v['constraint']} on axis A{v['joint'] + 1}: "
            f"{v['value']:.6g} {unit} {rel} limit {v['limit']:.6g} {unit} at t={v['t']:.4g} s",
            details={"constraint": v["constraint"], "joint": v["joint"],
                     "axis": f"A{v['joint'] + 1}", "unit": unit, "t": v["t"],
                     "value": v["value"], "limit": v["limit"], "violations": violations},
        )
    return report
