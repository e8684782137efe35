"""The minimum-distance filter (3.64) of IK solution sets (the one implementation)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def min_distance_filter(Q: ArrayLike, q_dist: float) -> FloatArray:
    """(3.64): keep solutions pairwise more than ``q_dist`` apart in the max norm.

    Greedy in the given order (deterministic): a solution is kept if it is farther than
    q_dist from every solution kept before it.
    """
    Q = np.asarray(Q, dtype=float)
    if len(Q) == 0:
        return Q.reshape(0, Q.shape[-1] if Q.ndim == 2 else 0)
    kept: list[int] = []
    for i in range(len(Q)):
        if not kept or np.min(np.max(np.abs(Q[kept] - Q[i]), axis=1)) > q_dist:
            kept.append(i)
    return Q[kept]


def dedupe(Q: FloatArray, tol: float = 1e-7) -> FloatArray:
    """Drop solutions within ``tol`` (max norm) of an earlier one."""
    return min_distance_filter(Q, tol)

