"""Contact processes (thesis 3.3-3.4) as the LBR iiwa's Cartesian impedance control runs them.

Model (quasi-static, rigid part, frictionless contact, the impedance as a Cartesian spring
K = diag(k_lat, k_lat, k_z) in the TCP frame):

- the planner plans the path on the surface as for any process; on every stroke (process
  segment) the COMMANDED path is offset into the part along the surface normal by
  d0 = (f_d - f_add cos(theta)) / k_n, where k_n = n^T R K R^T n is the spring's stiffness
  along the normal n (k_z when the tool is normal to the surface, theta the tilt between
  the tool z and the inward normal) and f_add the additional control force along tool z;
- the predicted normal force along the commanded path is F = k_n delta + f_add cos(theta),
  delta = penetration of the commanded TCP below the part's surface measured along the
  normal (closest point on the mesh); F <= 0 means contact is lost;
- misplacing the part by +-m along its normal changes delta by +-m (first order).

The offset joint path is solved per knot by Gauss-Newton on the TCP pose (pinocchio
Jacobians through ``CellKinematics.jacobian_tcp``), so the orientation and the arm angle
are kept. The force is predicted on the knots and at the middle of every knot interval of
the offset trajectory (the cubic Hermite spline the controller follows).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from cellsvc.errors import Infeasible, InvalidInput
from cellsvc.model.process import ContactSpec, ProcessSpec
from cellsvc.timing.torque import hermite_samples
from cellsvc.timing.trajectory import TimedTrajectory

FORCE_TOL = 0.10  # predicted force counts as held within +-10 % of f_d

__all__ = ["ContactPlan", "Stroke", "plan_contact"]


@dataclass
class Stroke:
    """One process segment of the trajectory executed in contact."""

    segment: int  # index into traj.segments
    path_segment: int | None
    k0: int  # first knot (inclusive)
    k1: int  # last knot (inclusive)
    offset_m: np.ndarray  # (k1-k0+1,) commanded offset d0 along the inward normal
    s_m: np.ndarray  # arc length of the samples along the stroke
    force_n: np.ndarray  # predicted normal force, nominal part
    force_plus_n: np.ndarray  # part moved toward the tool by misplacement_m
    force_minus_n: np.ndarray  # part moved away by misplacement_m

    def summary(self, spec: ContactSpec) -> dict[str, Any]:
        def lost(f: np.ndarray) -> list[list[float]]:
            bad = f <= 0.0
            if not bad.any():
                return []
            idx = np.nonzero(bad)[0]
            groups = np.split(idx, np.nonzero(np.diff(idx) > 1)[0] + 1)
            return [[round(float(self.s_m[g[0]]), 4), round(float(self.s_m[g[-1]]), 4)]
                    for g in groups]

        f_d = spec.force_n
        return {"segment": self.segment, "path_segment": self.path_segment,
                "length_m": float(self.s_m[-1]) if len(self.s_m) else 0.0,
                "offset_mm": [float(self.offset_m.min() * 1e3),
                              float(self.offset_m.max() * 1e3)],
                "force_min_n": float(self.force_n.min()),
                "force_max_n": float(self.force_n.max()),
                "held": bool(np.all(np.abs(self.force_n - f_d) <= FORCE_TOL * f_d)),
                "plus": {"min_n": float(self.force_plus_n.min()),
                         "max_n": float(self.force_plus_n.max()),
                         "over_limit": bool(self.force_plus_n.max() > spec.force_limit_n)},
                "minus": {"min_n": float(self.force_minus_n.min()),
                          "max_n": float(self.force_minus_n.max()),
                          "lost_at_s_m": lost(self.force_minus_n)}}


@dataclass
class ContactPlan:
    """The commanded (offset) trajectory and the force prediction of a contact process."""

    spec: ContactSpec
    trajectory: TimedTrajectory  # commanded: strokes offset into the part
    strokes: list[Stroke]
    surface: str  # "mesh" or "path tangent planes"
    report: dict[str, Any] = field(default_factory=dict)

    def stroke_segments(self) -> set[int]:
        return {s.segment for s in self.strokes}

    def figure_data(self) -> dict[str, Any]:
        return {"force_n": self.spec.force_n, "misplacement_m": self.spec.misplacement_m,
                "strokes": [{"s_m": s.s_m.tolist(), "force_n": s.force_n.tolist(),
                             "force_plus_n": s.force_plus_n.tolist(),
                             "force_minus_n": s.force_minus_n.tolist()}
                            for s in self.strokes]}


class _Surface:
    """Closest point and outward normal (toward the tool) of the part's surface in P."""

    def __init__(self, mesh: Any, path_poses: np.ndarray | None) -> None:
        self.mesh = mesh
        self.poses = path_poses

    def project(self, p: np.ndarray, z_t: np.ndarray, k_hint: np.ndarray | None
                ) -> tuple[np.ndarray, np.ndarray]:
        """(closest points, unit normals pointing out of the part) for points p (n, 3)."""
        if self.mesh is not None:
            import trimesh

            c, _, tri = trimesh.proximity.closest_point(self.mesh, p)
            n = np.asarray(self.mesh.face_normals)[tri]
        else:  # the plane of the nearest path pose (z_M points into the part)
            assert self.poses is not None and k_hint is not None
            H = self.poses[k_hint]
            n = -H[:, :3, 2]
            c = p - np.einsum("ij,ij->i", p - H[:, :3, 3], n)[:, None] * n
        # orient toward the tool: the tool z points into the part
        flip = np.einsum("ij,ij->i", n, z_t) > 0
        n = np.where(flip[:, None], -n, n)
        return c, n


def _normal_stiffness(spec: ContactSpec, R_P_T: np.ndarray, n: np.ndarray) -> np.ndarray:
    """n^T R K R^T n per sample: the impedance spring's stiffness along the normal."""
    nt = np.einsum("kji,kj->ki", R_P_T, n)  # n in the TCP frame
    return (spec.stiffness_lateral * (nt[:, 0] ** 2 + nt[:, 1] ** 2)
            + spec.stiffness_z * nt[:, 2] ** 2)


def _offset_configs(kin: Any, Q: np.ndarray, H_target: np.ndarray, iters: int = 4
                    ) -> np.ndarray:
    """Joint values whose TCP is at H_target (same orientation), from Q: Gauss-Newton with
    the minimum-norm step (keeps the arm angle of a redundant arm to first order)."""
    out = Q.copy()
    for i in range(len(Q)):
        q = out[i]
        for _ in range(iters):
            H = kin.tcp_in_workpiece(q)
            e = np.concatenate([H_target[i, :3, 3] - H[:3, 3],
                                0.5 * (np.cross(H[:3, 0], H_target[i, :3, 0])
                                       + np.cross(H[:3, 1], H_target[i, :3, 1])
                                       + np.cross(H[:3, 2], H_target[i, :3, 2]))])
            if np.max(np.abs(e)) < 1e-9:
                break
            q = q + np.linalg.pinv(kin.jacobian_tcp(q)) @ e
        out[i] = q
    return out


def _predict(kin: Any, spec: ContactSpec, surf: _Surface, Q: np.ndarray,
             k_hint: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted force (spring model), penetration and normal stiffness at configs Q."""
    H = kin.tcp_in_workpiece_batch(Q)
    p, z_t = H[:, :3, 3], H[:, :3, 2]
    c, n = surf.project(p, z_t, k_hint)
    delta = np.einsum("ij,ij->i", c - p, n)  # > 0: the commanded TCP is inside the part
    k_n = _normal_stiffness(spec, H[:, :3, :3], n)
    cos_t = np.clip(-np.einsum("ij,ij->i", n, z_t), 0.0, 1.0)
    return k_n * delta + spec.additional_force_n * cos_t, delta, k_n


def plan_contact(setup_or_kin: Any, traj: TimedTrajectory, process: ProcessSpec,
                 mesh: Any = None, path_poses: Any = None) -> ContactPlan:
    """Offset the strokes of ``traj`` into the part and predict the contact force.

    ``setup_or_kin``: the job's PlanningSetup (its ``kin`` and path) or a CellKinematics.
    ``mesh``: the part (trimesh, in the workpiece frame P); without it the surface is the
    tangent plane of each path pose (``path_poses``, default the setup's path).
    """
    if process.kind != "contact" or process.contact is None:
        raise InvalidInput("plan_contact needs a contact process (kind 'contact')",
                           field="process.kind")
    spec = process.contact
    kin = getattr(setup_or_kin, "kin", setup_or_kin)
    if not kin.tool_on_flange:
        raise InvalidInput("contact processes need the tool on the flange (the impedance "
                           "acts in the TCP frame)", field="cell.tool")
    if path_poses is None and hasattr(setup_or_kin, "path"):
        path_poses = np.asarray(setup_or_kin.path.poses, dtype=float)
    if mesh is None and path_poses is None:
        raise InvalidInput("contact prediction needs the part's mesh or the path poses",
                           field="workpiece")
    surf = _Surface(mesh, None if path_poses is None else np.asarray(path_poses, float))
    q_cmd = traj.q.copy()
    strokes: list[Stroke] = []
    for si, seg in enumerate(traj.segments):
        if seg.kind != "process" or seg.stop <= seg.start:
            continue
        strokes.append(_stroke(kin, spec, surf, traj, si, q_cmd))
    if not strokes:
        raise InvalidInput("the contact process has no process segment to press on",
                           field="path.segments")
    qd = _knot_velocities(traj, q_cmd)
    commanded = replace(traj, q=q_cmd, qd=qd, report=dict(traj.report))
    plan = ContactPlan(spec, commanded, strokes, "mesh" if mesh is not None
                       else "path tangent planes")
    plan.report = contact_report(plan)
    return plan


def _knot_hint(traj: TimedTrajectory, ts: np.ndarray) -> np.ndarray | None:
    """Path row nearest in time to each sample (for the path's tangent planes)."""
    wt = traj.report.get("waypoint_t")
    if not wt:
        return None
    rows = np.array([i for i, t in enumerate(wt) if t is not None])
    times = np.array([wt[i] for i in rows])
    return rows[np.clip(np.searchsorted(times, ts), 0, len(rows) - 1)]


def _stroke(kin: Any, spec: ContactSpec, surf: _Surface, traj: TimedTrajectory, si: int,
            q_cmd: np.ndarray) -> Stroke:
    seg = traj.segments[si]
    k = np.arange(seg.start, seg.stop + 1)
    Q = traj.q[k]
    H = kin.tcp_in_workpiece_batch(Q)
    hint = _knot_hint(traj, traj.t[k]) if surf.mesh is None else None
    _, n = surf.project(H[:, :3, 3], H[:, :3, 2], hint)
    k_n = _normal_stiffness(spec, H[:, :3, :3], n)
    cos_t = np.clip(-np.einsum("ij,ij->i", n, H[:, :3, 2]), 0.0, 1.0)
    d0 = (spec.force_n - spec.additional_force_n * cos_t) / k_n
    target = H.copy()
    target[:, :3, 3] = H[:, :3, 3] - d0[:, None] * n  # into the part
    Qc = _offset_configs(kin, Q, target)
    if not np.all(kin.robot.within_limits(Qc)):
        raise Infeasible(f"stroke {si}: the offset path ({d0.max() * 1e3:.1f} mm into the "
                         "part) leaves the joint limits", details={"constraint": "contact"})
    q_cmd[k] = Qc
    # samples of the commanded spline: knots and interval middles, in time order
    t_loc = traj.t[k]
    qd_loc = _knot_velocities(TimedTrajectory(t_loc, Qc, traj.qd[k], traj.qdd[k]), Qc)
    ts, Qs, _, _ = hermite_samples(t_loc, Qc, qd_loc)
    order = np.argsort(ts, kind="stable")
    ts, Qs = ts[order], Qs[order]
    keep = np.concatenate([[True], np.diff(ts) > 1e-12])
    ts, Qs = ts[keep], Qs[keep]
    hint_s = _knot_hint(traj, ts) if surf.mesh is None else None
    force, delta, kn_s = _predict(kin, spec, surf, Qs, hint_s)
    # the part shifted by +-m along its normal: penetration +-m (first order)
    m = spec.misplacement_m
    f_add = force - kn_s * delta
    plus = np.maximum(kn_s * (delta + m) + f_add, 0.0)
    minus = np.maximum(kn_s * (delta - m) + f_add, 0.0)
    p_s = kin.tcp_in_workpiece_batch(Qs)[:, :3, 3]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p_s, axis=0), axis=1))])
    return Stroke(si, seg.path_segment, int(k[0]), int(k[-1]), d0, s,
                  np.maximum(force, 0.0), plus, minus)


def _knot_velocities(traj: TimedTrajectory, q_cmd: np.ndarray) -> np.ndarray:
    """Knot velocities of the commanded path: the planned ones plus the time derivative of
    the (slowly varying) offset; rest states stay at rest."""
    dq = q_cmd - traj.q
    if len(traj.t) < 2 or not np.any(dq):
        return traj.qd.copy()
    ddq = np.gradient(dq, traj.t, axis=0, edge_order=1)
    rest = np.max(np.abs(traj.qd), axis=1) < 1e-12
    out = traj.qd + ddq
    out[rest] = 0.0
    return out


def contact_report(plan: ContactPlan) -> dict[str, Any]:
    spec = plan.spec
    strokes = [s.summary(spec) for s in plan.strokes]
    f_all = np.concatenate([s.force_n for s in plan.strokes])
    lost_minus = [s["segment"] for s in strokes if s["minus"]["lost_at_s_m"]]
    return {
        "force_n": spec.force_n, "stiffness_z_n_m": spec.stiffness_z,
        "stiffness_lateral_n_m": spec.stiffness_lateral,
        "stiffness_rot_nm_rad": spec.stiffness_rot, "damping": spec.damping,
        "additional_force_n": spec.additional_force_n, "force_limit_n": spec.force_limit_n,
        "contact_threshold_n": spec.contact_threshold_n, "surface": plan.surface,
        "predicted_min_n": float(f_all.min()), "predicted_max_n": float(f_all.max()),
        "held_within_10pct": all(s["held"] for s in strokes),
        "misplacement_mm": spec.misplacement_m * 1e3,
        "contact_lost_if_part_away": lost_minus,
        "over_force_limit_if_part_toward": [s["segment"] for s in strokes
                                            if s["plus"]["over_limit"]],
        "strokes": strokes,
        "model": "quasi-static spring: F = k_n * penetration + f_add cos(tilt); rigid part, "
                 "no friction, no controller dynamics",
    }
