"""The part's real pose from points touched on it: robust point-to-plane ICP on the mesh.

Correspondences are trimesh's (``trimesh.proximity.closest_point``: the closest point on
the triangle surface, and its face normal). trimesh's own ``registration.icp`` is
point-to-point (each point pulled to its closest surface point): with a handful of touched
points on a curved part it creeps along the surface for hundreds of iterations, and it has
no robust weights. Here each iteration solves the point-to-plane linearisation
(Chen-Medioni: residual n_i . (q_i - c_i), row [n_i, q_i x n_i]) with Huber weights
(iteratively reweighted least squares), so one touched point far off the surface (a burr,
a slipped probe) does not drag the pose. Directions the points do not constrain (all on
one plane, on a cylinder...) are reported by the conditioning of that Jacobian and kept at
the initial guess (a damped solve), never invented.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import ArrayLike

from cellsvc.calibration.results import CalibrationResult, FloatArray, conditioning, verdict
from cellsvc.errors import InvalidInput
from cellsvc.transforms import inv, make_transform, matrix_to_rpy

DOF_NAMES = ["translation x", "translation y", "translation z",
             "rotation about x", "rotation about y", "rotation about z"]


@dataclass(frozen=True)
class RegistrationOptions:
    """``huber``: residual (m) beyond which a point's weight falls off as huber/|r|;
    ``max_iterations``/``tol``: stop when the step is below ``tol`` (m and rad);
    ``threshold``: the verdict's limit on the worst distance to the surface (m);
    ``degenerate_ratio``: relative singular value below which a DoF counts as free."""

    huber: float = 3e-4
    max_iterations: int = 60
    tol: float = 1e-10
    threshold: float = 5e-4
    degenerate_ratio: float = 2e-2


def _rotvec_matrix(w: FloatArray) -> FloatArray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(w).as_matrix()


def _jacobian(q: FloatArray, n: FloatArray, centre: FloatArray, L: float) -> FloatArray:
    """Point-to-plane rows [n, ((q - centre) x n) / L]: rotation about ``centre`` scaled by
    the points' radius L so that both halves are in m (comparable singular values)."""
    return np.hstack([n, np.cross(q - centre, n) / L])


def _closest(mesh: trimesh.Trimesh, p: FloatArray, H: FloatArray
             ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(points in P, signed point-to-plane residuals, normals) at part pose H."""
    q = (p - H[:3, 3]) @ H[:3, :3]
    c, _, fid = trimesh.proximity.closest_point(mesh, q)
    nrm = np.asarray(mesh.face_normals)[fid]
    return q, np.einsum("ij,ij->i", q - c, nrm), nrm


def _huber_cost(r: FloatArray, k: float) -> float:
    a = np.abs(r)
    return float(np.sum(np.where(a <= k, 0.5 * a ** 2, k * (a - 0.5 * k))))


def _icp(p: FloatArray, mesh: trimesh.Trimesh, H0: FloatArray, o: RegistrationOptions
         ) -> tuple[FloatArray, int, FloatArray]:
    """Levenberg-Marquardt on the robust point-to-plane cost (IRLS weights per iteration);
    a step is kept only when the Huber cost at the new closest points decreases, so a
    poorly conditioned start cannot throw the part away."""
    H = H0.copy()
    q, r, nrm = _closest(mesh, p, H)
    cost = _huber_cost(r, o.huber)
    lam_rel = 1e-6
    it = 0
    w = np.ones(len(p))
    for it in range(1, o.max_iterations + 1):  # noqa: B007 (it is reported)
        w = np.minimum(1.0, o.huber / np.maximum(np.abs(r), 1e-15))
        centre = q.mean(axis=0)
        L = float(np.sqrt(np.mean(np.sum((q - centre) ** 2, axis=1)))) or 1.0
        J = _jacobian(q, nrm, centre, L)
        A = J.T @ (w[:, None] * J)
        g = J.T @ (w * r)
        scale = max(float(np.trace(A)) / 6.0, 1e-30)
        while True:
            x = np.linalg.solve(A + lam_rel * scale * np.eye(6), -g)
            v, rot = x[:3], x[3:] / L
            # Move the points in P: q' = R (q - centre) + centre + v
            R = _rotvec_matrix(rot)
            H_try = H @ inv(make_transform(R, v + centre - R @ centre))
            q_t, r_t, n_t = _closest(mesh, p, H_try)
            c_t = _huber_cost(r_t, o.huber)
            if c_t <= cost or lam_rel > 1e6:
                break
            lam_rel *= 10.0
        small = np.linalg.norm(v) < o.tol and np.linalg.norm(rot) < o.tol
        if c_t <= cost:
            H, q, r, nrm, cost = H_try, q_t, r_t, n_t, c_t
            lam_rel = max(lam_rel / 10.0, 1e-9)
        if small or lam_rel > 1e6:
            break
    return H, it, w


def register_part(points_W: ArrayLike, mesh: trimesh.Trimesh, H_W_P_guess: ArrayLike,
                  options: RegistrationOptions | None = None,
                  labels: list[str] | None = None) -> CalibrationResult:
    """Workpiece pose H_W_P from touched points ``points_W`` (n >= 3, m, in W) on
    ``mesh`` (in P, m), starting from the CAD pose ``H_W_P_guess``.

    Residual per point: its distance to the surface at the registered pose.
    ``extra``: signed distances at the registered and at the CAD pose (mm), iterations,
    the correction from the CAD pose (mm / deg),
    the Huber weights of the last iteration (a point with weight < 1 is an outlier
    candidate)."""
    o = options or RegistrationOptions()
    p = np.asarray(points_W, float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise InvalidInput("points: expected (n >= 3, 3) touched points in m", field="points")
    if not np.all(np.isfinite(p)):
        raise InvalidInput("points: non-finite values", field="points")
    H0 = np.asarray(H_W_P_guess, float)
    H, it, w = _icp(p, mesh, H0, o)
    q, signed, nrm = _closest(mesh, p, H)
    dist = np.abs(signed)
    centre = q.mean(axis=0)
    L = float(np.sqrt(np.mean(np.sum((q - centre) ** 2, axis=1)))) or 1.0
    cond = conditioning(_jacobian(q, nrm, centre, L), DOF_NAMES, ratio=o.degenerate_ratio,
                        note=f"point-to-plane Jacobian in P, rotation about the points' "
                             f"centroid scaled by their RMS radius {L * 1e3:.1f} mm")
    lab = labels if labels is not None and len(labels) == len(p) else None
    ver = verdict(np.asarray(dist), o.threshold, "registration", lab)
    if cond.degenerate:
        ver.ok = False
        ver.message += ("; the points do not constrain all six DoF: "
                        + ", ".join(cond.weak_directions) + " kept at the CAD pose — touch "
                        "surfaces with other normals")
    D = inv(H0) @ H
    _, signed_cad, _ = _closest(mesh, p, H0)
    extra = {"signed_distance_mm": (signed * 1e3).tolist(),
             "signed_distance_cad_mm": (signed_cad * 1e3).tolist(), "iterations": it,
             "weights": w.tolist(),
             "correction_from_cad": {"translation_mm": (D[:3, 3] * 1e3).tolist(),
                                     "rpy_deg": np.degrees(matrix_to_rpy(D[:3, :3])).tolist(),
                                     "angle_deg": float(np.degrees(np.arccos(np.clip(
                                         (np.trace(D[:3, :3]) - 1) / 2, -1, 1))))}}
    return CalibrationResult("registration", H, np.asarray(dist, float), ver, cond, "H_W_P",
                             extra)


def suggest_touch_points(mesh: trimesh.Trimesh, n: int = 6, *, candidates: int = 400,
                         seed: int = 0) -> FloatArray:
    """``n`` points on the mesh (in P) that constrain the pose well: greedy D-optimal
    choice among ``candidates`` evenly sampled surface points (each step adds the point
    that most increases log det of the point-to-plane information matrix). A touch plan
    for the operator; deterministic for a seed."""
    if n < 3:
        raise InvalidInput("n: at least 3 points", field="n")
    pts, fid = trimesh.sample.sample_surface_even(mesh, candidates, seed=seed)
    nrm = np.asarray(mesh.face_normals)[fid]
    centre = pts.mean(axis=0)
    L = float(np.sqrt(np.mean(np.sum((pts - centre) ** 2, axis=1)))) or 1.0
    J = _jacobian(pts, nrm, centre, L)
    A = 1e-6 * np.eye(6)
    chosen: list[int] = []
    for _ in range(min(n, len(pts))):
        # log det(A + j j^T) - log det(A) = log(1 + j^T A^-1 j)
        gain = np.einsum("ij,jk,ik->i", J, np.linalg.inv(A), J)
        gain[chosen] = -np.inf
        k = int(np.argmax(gain))
        chosen.append(k)
        A = A + np.outer(J[k], J[k])
    return np.asarray(pts[chosen], float)
