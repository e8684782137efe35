"""Rigid transforms in SI units (m, rad). Frame naming follows the thesis: ``H_X_Y`` is the
pose of frame Y in frame X, so ``H_X_Z = H_X_Y @ H_Y_Z``.

KUKA conventions (mm, deg, A/B/C) live in :mod:`cellsvc.units`, not here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cellsvc.errors import InvalidInput

FloatArray = NDArray[np.float64]

ORTHO_TOL = 1e-6


def rot_x(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rpy_to_matrix(rpy: ArrayLike) -> FloatArray:
    """Roll-pitch-yaw about the fixed axes x, y, z: R = Rz(phi_z) Ry(phi_y) Rx(phi_x) (2.2)."""
    r = np.asarray(rpy, dtype=float)
    return rot_z(r[2]) @ rot_y(r[1]) @ rot_x(r[0])


def matrix_to_rpy(R: ArrayLike) -> FloatArray:
    """Inverse of :func:`rpy_to_matrix`; returns [phi_x, phi_y, phi_z]. Works on (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    phi_y = np.arctan2(-R[..., 2, 0], np.hypot(R[..., 0, 0], R[..., 1, 0]))
    phi_z = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    phi_x = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    return np.stack([phi_x, phi_y, phi_z], axis=-1)


def skew(v: ArrayLike) -> FloatArray:
    """S(v): the cross-product matrix, S(v) w = v x w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def make_transform(R: ArrayLike | None = None, p: ArrayLike | None = None) -> FloatArray:
    H = np.eye(4)
    if R is not None:
        H[:3, :3] = np.asarray(R, dtype=float)
    if p is not None:
        H[:3, 3] = np.asarray(p, dtype=float)
    return H


def inv(H: ArrayLike) -> FloatArray:
    """Inverse of a homogeneous transform (2.5); works on (..., 4, 4)."""
    H = np.asarray(H, dtype=float)
    R = H[..., :3, :3]
    p = H[..., :3, 3]
    out = np.zeros_like(H)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, p)
    out[..., 3, 3] = 1.0
    return out


def quat_to_matrix(q: ArrayLike, *, scalar_first: bool = True, tol: float = 1e-6) -> FloatArray:
    """Unit quaternion [w, x, y, z] (or [x, y, z, w]) to a rotation matrix.

    Quaternions must be normalised within ``tol``: a silently renormalised typo is worse
    than an error.
    """
    q = np.asarray(q, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise InvalidInput("quaternion must be 4 finite numbers")
    n = np.linalg.norm(q)
    if abs(n - 1.0) > tol:
        raise InvalidInput(f"quaternion is not normalised (norm {n:.9f}, tolerance {tol:g})")
    w, x, y, z = (q if scalar_first else q[[3, 0, 1, 2]]) / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat_tuple(R: Sequence[Sequence[float]]) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation given as nested lists of floats, w >= 0 (Shepperd).

    Python floats: for one 3x3 matrix this is several times cheaper than numpy scalars,
    which matters in the per-pose optimiser."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    tr = r00 + r11 + r22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    if q[0] < 0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return q


def matrix_to_quat(R: ArrayLike) -> FloatArray:
    """Rotation matrix to unit quaternion [w, x, y, z] with w >= 0."""
    q = np.array(matrix_to_quat_tuple(np.asarray(R, dtype=float).tolist()))
    return q / np.linalg.norm(q)


def check_transform(H: ArrayLike, field: str = "pose", tol: float = ORTHO_TOL) -> FloatArray:
    """Validate a 4x4 homogeneous transform; raise :class:`InvalidInput` naming ``field``."""
    try:
        M = np.asarray(H, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{field}: not a numeric 4x4 matrix", field=field) from exc
    if M.shape != (4, 4):
        raise InvalidInput(f"{field}: expected a 4x4 matrix, got shape {M.shape}", field=field)
    if not np.all(np.isfinite(M)):
        raise InvalidInput(f"{field}: contains NaN or infinity", field=field)
    if np.max(np.abs(M[3] - [0, 0, 0, 1])) > tol:
        raise InvalidInput(f"{field}: last row must be [0, 0, 0, 1]", field=field)
    R = M[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > tol:
        raise InvalidInput(
            f"{field}: rotation is not orthonormal (max |R^T R - I| = {err:.3g} > {tol:g})",
            field=field,
        )
    if np.linalg.det(R) < 0:
        raise InvalidInput(f"{field}: rotation is a reflection (det < 0)", field=field)
    return M


def check_transforms(H: ArrayLike, field: str = "poses", tol: float = ORTHO_TOL) -> FloatArray:
    """Validate a stack (N, 4, 4); the error names the first bad index."""
    M = np.asarray(H, dtype=float)
    if M.ndim != 3 or M.shape[1:] != (4, 4):
        raise InvalidInput(f"{field}: expected shape (N, 4, 4), got {M.shape}", field=field)
    if not np.all(np.isfinite(M)):
        k = int(np.argwhere(~np.isfinite(M))[0][0])
        raise InvalidInput(f"{field}[{k}]: contains NaN or infinity", field=f"{field}[{k}]")
    R = M[:, :3, :3]
    err = np.max(np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)), axis=(1, 2))
    bad = np.flatnonzero((err > tol) | (np.linalg.det(R) < 0)
                         | (np.max(np.abs(M[:, 3] - [0, 0, 0, 1]), axis=1) > tol))
    if bad.size:
        k = int(bad[0])
        raise InvalidInput(
            f"{field}[{k}]: not a rigid transform (orthonormality error {err[k]:.3g})",
            field=f"{field}[{k}]",
            details={"bad_indices": bad[:50].tolist()},
        )
    return M
