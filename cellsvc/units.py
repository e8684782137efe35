"""The one place where KUKA conventions meet SI.

KUKA frames are X, Y, Z in millimetres and A, B, C in degrees, where
R = Rz(A) Ry(B) Rx(C) (rotations about Z, then the new Y, then the new X).
Everything inside cellsvc is metres and radians. Also the table of length units accepted
at the edges (:data:`LENGTH_UNITS`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cellsvc.transforms import make_transform, rot_x, rot_y, rot_z

MM = 1e-3
DEG = np.pi / 180.0
# Metres per unit of a length given at the edge (mesh files, SVG/JSON patterns, pose files,
# uploads): the one table of them.
LENGTH_UNITS: dict[str, float] = {"m": 1.0, "mm": MM, "cm": 1e-2, "in": 0.0254}


def m_to_mm(x: ArrayLike) -> NDArray[np.float64]:
    return np.asarray(x, dtype=float) / MM


def rad_to_deg(x: ArrayLike) -> NDArray[np.float64]:
    return np.degrees(np.asarray(x, dtype=float))


def deg_to_rad(x: ArrayLike) -> NDArray[np.float64]:
    return np.radians(np.asarray(x, dtype=float))


def abc_to_matrix(a_deg: float, b_deg: float, c_deg: float) -> NDArray[np.float64]:
    return rot_z(a_deg * DEG) @ rot_y(b_deg * DEG) @ rot_x(c_deg * DEG)


def matrix_to_abc(R: ArrayLike) -> tuple[float, float, float]:
    """Rotation matrix to KUKA A, B, C in degrees (B in [-90, 90]).

    At B = +-90 deg (gimbal lock) A and C are not unique; we put all of the rotation in A
    and set C = 0, as the KRC does.
    """
    R = np.asarray(R, dtype=float)
    sb = -R[2, 0]
    cb = float(np.hypot(R[0, 0], R[1, 0]))
    b = np.arctan2(sb, cb)
    if cb < 1e-9:
        a = np.arctan2(-R[0, 1], R[1, 1])  # with C = 0 this holds for B = +90 and -90
        c = 0.0
    else:
        a = np.arctan2(R[1, 0], R[0, 0])
        c = np.arctan2(R[2, 1], R[2, 2])
    return float(np.degrees(a)), float(np.degrees(b)), float(np.degrees(c))


def kuka_frame_to_matrix(xyzabc: ArrayLike) -> NDArray[np.float64]:
    """[X, Y, Z (mm), A, B, C (deg)] -> 4x4 transform in metres."""
    v = np.asarray(xyzabc, dtype=float)
    return make_transform(abc_to_matrix(v[3], v[4], v[5]), v[:3] * MM)


def matrix_to_kuka_frame(H: ArrayLike) -> tuple[float, float, float, float, float, float]:
    """4x4 transform in metres -> (X, Y, Z in mm, A, B, C in deg)."""
    H = np.asarray(H, dtype=float)
    x, y, z = (H[:3, 3] / MM).tolist()
    a, b, c = matrix_to_abc(H[:3, :3])
    return x, y, z, a, b, c
