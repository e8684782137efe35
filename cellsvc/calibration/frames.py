"""Measured tool and base frames, the way the KRC's commissioning dialogs measure them.

- :func:`tcp_4point` — KUKA "XYZ 4-point": the TCP touches one fixed reference tip from
  >= 4 flange orientations; least squares over R_i t + p_i = c (t: TCP in the flange,
  c: the tip in the robot base). Residual per pose = |R_i t + p_i - c|.
- :func:`tcp_abc_2point` — KUKA "ABC 2-point": with the TCP known, a point on the tool's
  -X axis and a point in its XY plane (+Y side) are brought to the same reference tip; the
  tool's X axis is its working direction (KUKA's convention).
- :func:`base_3point` — KUKA "3-point": origin, a point on +X, a point in the XY plane
  (+Y side), TCP positions in the robot base frame.
- :func:`base_least_squares` — more points: either touched points with known nominal
  coordinates in the base (fixture reference marks; a rigid Kabsch/SVD fit) or the 3-point
  roles repeated (several points on the origin, on +X and in the XY plane; fitted with
  scipy's least squares from the 3-point solution).

All poses and points in SI (m); inputs in KUKA units are converted by
:mod:`cellsvc.calibration.measurements`. Frames returned as 4x4 H.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from cellsvc.calibration.results import (
    DEFAULT_THRESHOLD,
    CalibrationResult,
    Conditioning,
    FloatArray,
    conditioning,
    verdict,
)
from cellsvc.errors import InvalidInput
from cellsvc.transforms import make_transform

MIN_LEVER = 5e-3  # m: a 2-point/3-point lever arm below this cannot define an axis
ROLES = ("origin", "x", "xy")


def _poses(H: ArrayLike, field: str, n_min: int) -> FloatArray:
    H = np.asarray(H, float)
    if H.ndim != 3 or H.shape[1:] != (4, 4):
        raise InvalidInput(f"{field}: expected (n, 4, 4) flange poses H_B_E", field=field)
    if len(H) < n_min:
        raise InvalidInput(f"{field}: {len(H)} poses given, the method needs at least {n_min}",
                           field=field)
    if not np.all(np.isfinite(H)):
        raise InvalidInput(f"{field}: non-finite values", field=field)
    return H


def _points(p: ArrayLike, field: str, n_min: int) -> FloatArray:
    p = np.asarray(p, float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInput(f"{field}: expected (n, 3) points in m", field=field)
    if len(p) < n_min:
        raise InvalidInput(f"{field}: {len(p)} points given, at least {n_min} needed",
                           field=field)
    if not np.all(np.isfinite(p)):
        raise InvalidInput(f"{field}: non-finite values", field=field)
    return p


def _labels(n: int, labels: Sequence[str] | None) -> list[str]:
    return list(labels) if labels is not None and len(labels) == n else \
        [f"row {i + 1}" for i in range(n)]


# ------------------------------------------------------------------------------ TCP
def tcp_4point(H_B_E: ArrayLike, *, threshold: float = DEFAULT_THRESHOLD,
               labels: Sequence[str] | None = None) -> CalibrationResult:
    """TCP position (H_E_T with identity rotation) from >= 4 flange poses touching one
    point. ``extra["point_B"]``: the touched reference tip in the robot base (m)."""
    H = _poses(H_B_E, "poses", 4)
    n = len(H)
    R, p = H[:, :3, :3], H[:, :3, 3]
    A = np.zeros((3 * n, 6))
    A[:, :3] = R.reshape(3 * n, 3)
    A[:, 3:] = -np.tile(np.eye(3), (n, 1))
    x, *_ = np.linalg.lstsq(A, -p.reshape(-1), rcond=None)
    t, c = x[:3], x[3:]
    res = np.linalg.norm(np.einsum("nij,j->ni", R, t) + p - c, axis=1)
    cond = conditioning(A, ["tcp x", "tcp y", "tcp z", "tip x", "tip y", "tip z"],
                        note="flange orientations must differ about two axes")
    lab = _labels(n, labels)
    v = verdict(res, threshold, "TCP 4-point", lab)
    if cond.degenerate:
        v.ok = False
        v.message += "; the orientations do not determine the TCP (" + \
            ", ".join(cond.weak_directions) + ")"
    return CalibrationResult("tcp", make_transform(None, t), res, v, cond, "H_E_T",
                             {"point_B": c.tolist(),
                              "angle_spread_deg": _angle_spread_deg(R)})


def _angle_spread_deg(R: FloatArray) -> float:
    """Largest rotation angle between any two flange orientations (a 4-point quality hint)."""
    best = 0.0
    for i in range(len(R)):
        c = (np.einsum("kij,ij->k", R[i + 1:], R[i]) - 1.0) / 2.0
        if c.size:
            best = max(best, float(np.degrees(np.arccos(np.clip(c.min(), -1, 1)))))
    return best


def tcp_abc_2point(H_B_E: ArrayLike, t_E: ArrayLike, *,
                   threshold: float = DEFAULT_THRESHOLD) -> CalibrationResult:
    """TCP orientation by KUKA's ABC 2-point method.

    ``H_B_E``: three flange poses — (0) the TCP on the reference tip, (1) a point on the
    tool's -X axis (behind the TCP) on the tip, (2) a point in the tool's XY plane with
    positive Y on the tip. ``t_E``: the TCP position in the flange (from :func:`tcp_4point`).
    Returns H_E_T (rotation and the given position). No redundancy: the residuals are 0 by
    construction; the lever arms (distance of the two points from the TCP / the X axis)
    are the conditioning (an angle error is about the touch error over the lever arm)."""
    H = _poses(H_B_E, "poses", 3)
    if len(H) != 3:
        raise InvalidInput(f"poses: the 2-point method takes exactly 3 poses, {len(H)} given",
                           field="poses")
    t = np.asarray(t_E, float).reshape(3)
    c = H[0, :3, :3] @ t + H[0, :3, 3]
    q1 = H[1, :3, :3].T @ (c - H[1, :3, 3])   # the -X point, in the flange
    q2 = H[2, :3, :3].T @ (c - H[2, :3, 3])   # the XY-plane point, in the flange
    d1 = t - q1
    lever1 = float(np.linalg.norm(d1))
    x = d1 / max(lever1, 1e-12)
    w = q2 - t
    y_raw = w - (w @ x) * x
    lever2 = float(np.linalg.norm(y_raw))
    cond = Conditioning([lever1, lever2], lever1 / max(lever2, 1e-12) if lever2 else np.inf,
                        int(lever1 >= MIN_LEVER) + int(lever2 >= MIN_LEVER), 2,
                        lever1 < MIN_LEVER or lever2 < MIN_LEVER,
                        [nm for nm, lv in (("tool X axis", lever1), ("tool Y axis", lever2))
                         if lv < MIN_LEVER],
                        "lever arms in m: point on -X behind the TCP, XY point off the X axis")
    if cond.degenerate:
        raise InvalidInput("poses: the touched points are within "
                           f"{MIN_LEVER * 1e3:.0f} mm of the TCP / its X axis: "
                           f"{', '.join(cond.weak_directions)} undefined", field="poses",
                           details=cond.to_dict())
    y = y_raw / lever2
    R = np.column_stack([x, y, np.cross(x, y)])
    res = np.zeros(3)
    v = verdict(np.zeros(0), threshold, "TCP ABC 2-point")
    return CalibrationResult("tcp_abc", make_transform(R, t), res, v, cond, "H_E_T",
                             {"point_B": c.tolist()})


# ------------------------------------------------------------------------------ base
def _frame_from_3(o: FloatArray, px: FloatArray, pxy: FloatArray) -> tuple[FloatArray, float,
                                                                            float]:
    ex = px - o
    lx = float(np.linalg.norm(ex))
    x = ex / max(lx, 1e-12)
    w = pxy - o
    yr = w - (w @ x) * x
    ly = float(np.linalg.norm(yr))
    y = yr / max(ly, 1e-12)
    return make_transform(np.column_stack([x, y, np.cross(x, y)]), o), lx, ly


def base_3point(points_B: ArrayLike, *, threshold: float = DEFAULT_THRESHOLD
                ) -> CalibrationResult:
    """BASE frame (H_B_Base) from three TCP positions in the robot base: origin, a point on
    +X, a point in the XY plane on the +Y side. Exact (no redundancy: residuals 0)."""
    p = _points(points_B, "points", 3)
    if len(p) != 3:
        raise InvalidInput(f"points: the 3-point method takes exactly 3 points, {len(p)} given"
                           " (use base_least_squares for more)", field="points")
    H, lx, ly = _frame_from_3(p[0], p[1], p[2])
    cond = Conditioning([lx, ly], lx / ly if ly else np.inf,
                        int(lx >= MIN_LEVER) + int(ly >= MIN_LEVER), 2,
                        lx < MIN_LEVER or ly < MIN_LEVER,
                        [nm for nm, lv in (("X axis (point 2 near the origin)", lx),
                                           ("XY plane (point 3 near the X axis)", ly))
                         if lv < MIN_LEVER],
                        "lever arms in m; the angle error is about touch error / lever")
    if cond.degenerate:
        raise InvalidInput("points: " + "; ".join(cond.weak_directions)
                           + f" (lever below {MIN_LEVER * 1e3:.0f} mm)", field="points",
                           details=cond.to_dict())
    v = verdict(np.zeros(0), threshold, "BASE 3-point")
    return CalibrationResult("base", H, np.zeros(3), v, cond, "H_B_Base",
                             {"lever_x_m": lx, "lever_y_m": ly})


def base_least_squares(points_B: ArrayLike, *, nominal: ArrayLike | None = None,
                       roles: Sequence[str] | None = None,
                       threshold: float = DEFAULT_THRESHOLD,
                       labels: Sequence[str] | None = None) -> CalibrationResult:
    """BASE frame from more than three points, least squares.

    ``nominal`` (n, 3): the points' known coordinates in the base frame (e.g. reference
    bores of a fixture from CAD) -> rigid fit p_B = R p_nom + o (Kabsch/SVD), residual per
    point |R p_nom + o - p_B|. Otherwise ``roles`` (one of origin | x | xy per point, each
    at least once) -> origin points fit the origin, x points the +X axis, xy points the
    XY plane; residual per point = its distance to that element."""
    p = _points(points_B, "points", 3)
    lab = _labels(len(p), labels)
    if nominal is not None:
        return _kabsch(p, _points(nominal, "nominal", 3), threshold, lab)
    if roles is None or len(roles) != len(p):
        raise InvalidInput("roles: one role per point (origin | x | xy) or nominal "
                           "coordinates are needed", field="roles")
    bad = [i for i, r in enumerate(roles) if r not in ROLES]
    if bad:
        raise InvalidInput(f"roles: {lab[bad[0]]}: role {roles[bad[0]]!r} is not one of "
                           f"{list(ROLES)}", field="roles")
    return _roles_fit(p, np.asarray(roles), threshold, lab)


def _kabsch(p: FloatArray, nom: FloatArray, threshold: float, lab: list[str]
            ) -> CalibrationResult:
    if len(nom) != len(p):
        raise InvalidInput(f"nominal: {len(nom)} points for {len(p)} measured", field="nominal")
    cp, cn = p.mean(axis=0), nom.mean(axis=0)
    U, _, Vt = np.linalg.svd((nom - cn).T @ (p - cp))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    o = cp - R @ cn
    res = np.linalg.norm(nom @ R.T + o - p, axis=1)
    cond = _rigid_conditioning(nom - cn)
    v = verdict(res, threshold, "BASE least squares", lab)
    if cond.degenerate:
        v.ok = False
        v.message += "; the nominal points do not fix the rotation (" + \
            ", ".join(cond.weak_directions) + ")"
    return CalibrationResult("base_lsq", make_transform(R, o), res, v, cond, "H_B_Base",
                             {"method": "nominal"})


def _rigid_conditioning(centred: FloatArray) -> Conditioning:
    """A rigid fit of point pairs: translation always fixed; rotation about an axis fixed
    by the spread of the points perpendicular to it (collinear points: the line's axis is
    free). Jacobian of the point positions wrt (t, rotation * L), L = RMS radius."""
    L = float(np.sqrt(np.mean(np.sum(centred ** 2, axis=1)))) or 1.0
    rows = []
    for q in centred:
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1.0
            rows.append(np.concatenate([e, np.cross(q, e) / L]))  # d(w x q)_k / dw
    return conditioning(np.array(rows), ["tx", "ty", "tz", "rx", "ry", "rz"],
                        note=f"rotation columns scaled by the points' RMS radius {L:.4f} m")


def _roles_fit(p: FloatArray, roles: np.ndarray, threshold: float, lab: list[str]
               ) -> CalibrationResult:
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    for r in ROLES:
        if not np.any(roles == r):
            raise InvalidInput(f"roles: no point with role {r!r}", field="roles")
    H0, _, _ = _frame_from_3(p[roles == "origin"].mean(axis=0), p[roles == "x"].mean(axis=0),
                             p[roles == "xy"].mean(axis=0))
    L = float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1)))) or 1.0

    def frame(x: FloatArray) -> FloatArray:
        return H0 @ make_transform(Rotation.from_rotvec(x[3:] / L).as_matrix(), x[:3])

    def resid(x: FloatArray) -> FloatArray:
        H = frame(x)
        q = (p - H[:3, 3]) @ H[:3, :3]       # the points in the base frame
        out = np.empty((len(p), 3))
        o = roles == "origin"
        out[o] = q[o]
        xr = roles == "x"
        out[xr] = np.column_stack([np.minimum(q[xr, 0], 0.0), q[xr, 1], q[xr, 2]])
        yr = roles == "xy"
        out[yr] = np.column_stack([np.zeros(yr.sum()), np.minimum(q[yr, 1], 0.0), q[yr, 2]])
        return out.reshape(-1)

    sol = least_squares(resid, np.zeros(6), method="lm", xtol=1e-15, ftol=1e-15)
    H = frame(sol.x)
    res = np.linalg.norm(sol.fun.reshape(-1, 3), axis=1)
    cond = conditioning(sol.jac, ["tx", "ty", "tz", "rx", "ry", "rz"],
                        note=f"rotation columns scaled by the points' RMS radius {L:.4f} m")
    v = verdict(res, threshold, "BASE least squares", lab)
    if cond.degenerate:
        v.ok = False
        v.message += "; the points do not fix " + ", ".join(cond.weak_directions)
    return CalibrationResult("base_lsq", H, res, v, cond, "H_B_Base", {"method": "roles"})
