"""Torque-limited timing: toppra's joint-torque constraint, RNEA verification, slowed moves.

- TOPPRA chains get toppra's own ``JointTorqueConstraint`` (inverse dynamics = pinocchio's
  RNEA with the tool load) beside the velocity and acceleration constraints.
- Ruckig free moves are jerk-limited but know no torque: each is checked by RNEA and, if it
  exceeds a limit, uniformly slowed down in time (t -> k t). With t scaled by k the
  dynamic part of the torque scales by 1/k^2 exactly (tau = M(q) qdd + C(q, qd) qd + g(q)),
  so the smallest k follows from the gravity and dynamic parts of one RNEA pass.
- Every timed trajectory is verified by RNEA on samples of what the controller follows
  (the cubic Hermite spline through the knots): at both ends and the middle of every knot
  interval.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from toppra.constraint import DiscretizationType, JointTorqueConstraint

from cellsvc.dynamics import DynamicsModel, dynamics_model
from cellsvc.errors import Infeasible, InvalidInput
from cellsvc.timing.trajectory import TimedTrajectory

TORQUE_TOL = 0.01  # verified torque may exceed the limit by at most 1 %
_PLAN_MARGIN = 0.98  # TOPPRA and the move slow-down plan with 98 % of the torque limit


@dataclass
class TorqueLimits:
    """The dynamics and torque limits one timing job respects."""

    dyn: DynamicsModel
    tau_max: np.ndarray

    def constraint(self, margin: float) -> JointTorqueConstraint:
        lim = self.tau_max * margin * _PLAN_MARGIN
        return JointTorqueConstraint(self.dyn.rnea, np.stack([-lim, lim], axis=1),
                                     np.zeros(self.dyn.dof),
                                     discretization_scheme=DiscretizationType.Interpolation)


def resolve_torque(kin: Any, enabled: bool | None) -> TorqueLimits | None:
    """The torque limits of a job: ``enabled`` None follows the cell (``limits.tau_max``:
    on for the built-in iiwa), False switches off, True requires them (InvalidInput if the
    robot has no inertial parameters or no limits are known)."""
    if enabled is False or kin is None:
        if enabled and kin is None:
            raise InvalidInput("torque_limited needs a cell (the robot's dynamics)",
                               field="torque_limited")
        return None
    robot, cell = kin.robot, kin.cell
    from cellsvc.dynamics import cell_tau_max

    tau = cell_tau_max(cell, robot)
    if enabled is None and (tau is None or not robot.has_dynamics):
        return None
    if tau is None:
        raise InvalidInput(f"torque_limited: no torque limits for {robot.name}; set the "
                           "cell's limits.tau_max (N m)", field="limits.tau_max")
    dyn = dynamics_model(kin, tau_max=tau)
    assert dyn.tau_max is not None
    return TorqueLimits(dyn, dyn.tau_max)


def hermite_samples(t: np.ndarray, q: np.ndarray, qd: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(times, q, qd, qdd) at the start, middle and end of every knot interval of the cubic
    Hermite spline (the acceleration is taken inside the interval at its ends)."""
    if len(t) < 2:
        z = np.zeros_like(q)
        return t.copy(), q.copy(), z, z.copy()
    h = np.diff(t)[:, None]
    p0, p1, m0, m1 = q[:-1], q[1:], qd[:-1] * h, qd[1:] * h
    dp = p1 - p0
    ts, qs, vs, accs = [], [], [], []
    for s in (0.0, 0.5, 1.0):
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, \
            -2 * s**3 + 3 * s**2, s**3 - s**2
        qs.append(h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1)
        vs.append(-(6 * s**2 - 6 * s) * dp / h + (3 * s**2 - 4 * s + 1) * qd[:-1]
                  + (3 * s**2 - 2 * s) * qd[1:])
        accs.append((-(12 * s - 6) * dp / h + (6 * s - 4) * m0 / h + (6 * s - 2) * m1 / h) / h)
        ts.append(t[:-1] + s * h[:, 0])
    return (np.concatenate(ts), np.concatenate(qs), np.concatenate(vs),
            np.concatenate(accs))


def torque_ratio(tl: TorqueLimits, t: np.ndarray, q: np.ndarray, qd: np.ndarray) -> float:
    """max |tau| / tau_max over the Hermite samples of (t, q, qd)."""
    _, Q, QD, QDD = hermite_samples(t, q, qd)
    tau = tl.dyn.torques(Q, QD, QDD)
    return float(np.max(np.abs(tau) / tl.tau_max)) if len(tau) else 0.0


def _static_infeasible(tl: TorqueLimits, g: np.ndarray, lim: np.ndarray) -> Infeasible:
    i, j = (int(x) for x in np.argwhere(np.abs(g) > lim)[0])
    return Infeasible(
        f"static torque of A{j + 1} is {abs(g[i, j]):.1f} N m, above its limit "
        f"{tl.tau_max[j]:.0f} N m (tool load too heavy for this pose)",
        details={"constraint": "joint_torque", "axis": f"A{j + 1}",
                 "value": float(abs(g[i, j])), "limit": float(tl.tau_max[j])})


def check_static(tl: TorqueLimits | None, Q: np.ndarray) -> None:
    """Infeasible when gravity alone (with the tool load) exceeds a torque limit on Q: no
    timing can fix that."""
    if tl is None:
        return
    g = tl.dyn.gravity(np.atleast_2d(Q))
    lim = tl.tau_max * _PLAN_MARGIN
    if np.any(np.abs(g) > lim):
        raise _static_infeasible(tl, g, lim)


def slow_down_factor(tl: TorqueLimits, t: np.ndarray, q: np.ndarray, qd: np.ndarray
                     ) -> float:
    """Smallest time scale k >= 1 with |g + d / k^2| <= 0.98 tau_max on every sample (g the
    gravity part, d the dynamic part of the RNEA torque). Infeasible if gravity alone is
    over the limit."""
    _, Q, QD, QDD = hermite_samples(t, q, qd)
    g = tl.dyn.gravity(Q)
    d = tl.dyn.torques(Q, QD, QDD) - g
    lim = tl.tau_max * _PLAN_MARGIN
    if np.any(np.abs(g) > lim):
        raise _static_infeasible(tl, g, lim)
    if np.all(np.abs(g + d) <= lim):
        return 1.0
    # per sample and joint: need |g + d u| <= lim with u = 1/k^2 in (0, 1]; the bound on u
    # is linear: d u <= lim - g and -d u <= lim + g
    with np.errstate(divide="ignore", invalid="ignore"):
        u_hi = np.where(d > 0, (lim - g) / d, np.where(d < 0, (lim + g) / -d, np.inf))
    u = float(np.clip(np.min(u_hi), 1e-6, 1.0))
    return float(1.0 / np.sqrt(u))


def slow_free_moves(tl: TorqueLimits | None, pieces: list[Any], warnings: list[str]
                    ) -> tuple[list[Any], list[dict[str, Any]]]:
    """Scale every Ruckig piece in time until RNEA holds the torque limits (in place);
    returns the pieces and one report entry per slowed move."""
    slowed: list[dict[str, Any]] = []
    if tl is None:
        return pieces, slowed
    for pc in pieces:
        if not pc.segs or pc.segs[0][0].method != "ruckig" or len(pc.t) < 2:
            continue
        k = slow_down_factor(tl, pc.t, pc.q, pc.qd)
        if k <= 1.0 + 1e-9:
            continue
        k *= 1.0 + 1e-6
        pc.t = pc.t * k
        pc.qd = pc.qd / k
        pc.qdd = pc.qdd / (k * k)
        seg = pc.segs[0][0]
        what = f"{seg.kind} move" + (f" {seg.name}" if seg.name else "")
        warnings.append(f"{what}: slowed down by {k:.3f}x to hold the joint torque limits "
                        "(Ruckig plans velocity, acceleration and jerk only)")
        slowed.append({"kind": seg.kind, "name": seg.name, "time_scale": k,
                       "duration_s": float(pc.t[-1])})
    return pieces, slowed


def verify_torques(tl: TorqueLimits | None, traj: TimedTrajectory, tol: float = TORQUE_TOL,
                   max_plot_samples: int = 600) -> dict[str, Any] | None:
    """RNEA on the Hermite samples of the whole trajectory; Infeasible above the limit
    (1 + tol). Returns the torque report (peak use per joint, a decimated use profile)."""
    if tl is None:
        return None
    t0 = time.perf_counter()
    ts, Q, QD, QDD = hermite_samples(traj.t, traj.q, traj.qd)
    tau = tl.dyn.torques(Q, QD, QDD)
    use = np.abs(tau) / tl.tau_max
    dt_s = time.perf_counter() - t0
    peak = use.max(axis=0) if len(use) else np.zeros(tl.dyn.dof)
    if np.any(peak > 1 + tol):
        i, j = np.unravel_index(int(np.argmax(use)), use.shape)
        raise Infeasible(
            f"joint torque of A{j + 1} reaches {abs(tau[i, j]):.1f} N m at t = {ts[i]:.3f} s, "
            f"above its limit {tl.tau_max[j]:.0f} N m", details={
                "constraint": "joint_torque", "axis": f"A{j + 1}", "t": float(ts[i]),
                "value": float(abs(tau[i, j])), "limit": float(tl.tau_max[j])})
    order = np.argsort(ts, kind="stable")
    step = max(1, len(order) // max_plot_samples)
    pick = order[::step]
    return {"tau_max_nm": tl.tau_max.tolist(), "peak_use": peak.tolist(),
            "peak_nm": np.abs(tau).max(axis=0).tolist() if len(tau) else [],
            "samples": len(ts), "verify_s": dt_s,
            "verify_s_per_motion_s": dt_s / max(traj.duration, 1e-9),
            "binding_joints": [f"A{j + 1}" for j in np.nonzero(peak > 0.95)[0]],
            "source": tl.dyn.source,
            "profile": {"t": ts[pick].round(4).tolist(), "use": use[pick].round(4).tolist()}}


def torque_binding_note(rep: dict[str, Any]) -> str:
    """The warning that names the joints whose torque limit binds (peak use > 95 %)."""
    peaks = ", ".join(f"{j} {rep['peak_use'][int(j[1:]) - 1]:.0%}"
                      for j in rep["binding_joints"])
    return (f"joint torque limits bind ({peaks} of the limit, RNEA with the tool load): the "
            "timing is slower there than the velocity and acceleration limits alone allow")
