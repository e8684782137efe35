"""Forward kinematics of a pinocchio model vectorised over many configurations.

The per-configuration loop of :meth:`RobotModel.joint_frames_batch` costs one pinocchio call
per row; for the ladder graph's 10^5-10^6 nodes the joint placements are instead computed
joint by joint for all rows at once (numpy), for revolute and prismatic joints.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cellsvc.transforms import skew


def _axis_rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations about the unit ``axis`` (Rodrigues), vectorised."""
    a = axis / np.linalg.norm(axis)
    K = skew(a)
    s = np.sin(angles)[:, None, None]
    c = np.cos(angles)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


_REVOLUTE = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2,
             "JointModelRevoluteUnaligned": -1}
_PRISMATIC = {"JointModelPX": 0, "JointModelPY": 1, "JointModelPZ": 2,
              "JointModelPrismaticUnaligned": -1}


def fk_stack(model: Any, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Joint-major oMi: rotations (njoints, n, 3, 3), translations (njoints, n, 3); the
    constant placements are applied as one (3n x 3) GEMM each."""
    n = len(Q)
    nj = int(model.njoints)
    R = np.empty((nj, n, 3, 3))
    t = np.empty((nj, n, 3))
    R[0] = np.eye(3)
    t[0] = 0.0
    for j in range(1, nj):
        jm = model.joints[j]
        name = jm.shortname()
        qi = Q[:, int(jm.idx_q)]
        pl = model.jointPlacements[j]
        MR = np.asarray(pl.rotation)
        Mt = np.asarray(pl.translation)
        p = int(model.parents[j])
        Rp2 = R[p].reshape(-1, 3)
        t[j] = t[p] + (Rp2 @ Mt).reshape(n, 3)
        RpM = (Rp2 @ MR).reshape(n, 3, 3)
        if name in _REVOLUTE:
            ax = _REVOLUTE[name]
            if ax < 0:
                R[j] = RpM @ _axis_rotations(np.asarray(jm.extract().axis, dtype=float), qi)
                continue
            # A rotation about a coordinate axis mixes two columns of RpM only.
            c, s = np.cos(qi)[:, None], np.sin(qi)[:, None]
            i1, i2 = [(1, 2), (2, 0), (0, 1)][ax]
            Rj = R[j]
            Rj[:, :, ax] = RpM[:, :, ax]
            Rj[:, :, i1] = c * RpM[:, :, i1] + s * RpM[:, :, i2]
            Rj[:, :, i2] = c * RpM[:, :, i2] - s * RpM[:, :, i1]
        elif name in _PRISMATIC:
            ax = _PRISMATIC[name]
            axis = (np.asarray(jm.extract().axis, dtype=float) if ax < 0 else np.eye(3)[ax])
            R[j] = RpM
            t[j] += (RpM.reshape(-1, 3) @ axis).reshape(n, 3) * qi[:, None]
        else:
            return None
    return R, t


def joint_placements_batch(model: Any, Q: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray] | None:
    """oMi of a pinocchio model for every row of Q, vectorised over rows: rotations
    (n, njoints, 3, 3) and translations (n, njoints, 3), index 0 = identity. None for joint
    types other than revolute / prismatic (the caller falls back to the exact checker)."""
    out = fk_stack(model, np.asarray(Q, dtype=float))
    if out is None:
        return None
    return out[0].swapaxes(0, 1), out[1].swapaxes(0, 1)
