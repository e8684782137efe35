"""The minimum-distance filter (3.64) of IK solution sets (the one implementation)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cellsvc.errors import InvalidInput

FloatArray = NDArray[np.float64]


def min_distance_indices(Q: ArrayLike, q_dist: float, q_ref: ArrayLike | None = None
                         ) -> NDArray[np.intp]:
    """(3.64): indices of a subset of the solutions Q (k, n) pairwise more than ``q_dist``
    apart in the max norm.

    Greedy and deterministic: candidates are visited in order of increasing max-norm distance
    to ``q_ref`` (ties and ``q_ref=None``: the given order); a candidate is kept if it is
    farther than ``q_dist`` from every solution kept so far. Returns the kept row indices in
    visiting order.
    """
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2:
        raise InvalidInput(f"solutions: expected shape (k, n), got {Q.shape}",
                           field="solutions")
    if not np.all(np.isfinite(Q)):
        raise InvalidInput("solutions: contains NaN or infinity", field="solutions")
    if not (np.isfinite(q_dist) and q_dist >= 0):
        raise InvalidInput(f"q_dist must be finite and >= 0, got {q_dist!r}", field="q_dist")
    k = Q.shape[0]
    if k == 0:
        return np.zeros(0, dtype=np.intp)
    if q_ref is None:
        order = np.arange(k)
    else:
        r = np.asarray(q_ref, dtype=float)
        if r.shape != (Q.shape[1],) or not np.all(np.isfinite(r)):
            raise InvalidInput(f"q_ref: expected {Q.shape[1]} finite values", field="q_ref")
        order = np.argsort(np.max(np.abs(Q - r), axis=1), kind="stable")
    alive = np.ones(k, dtype=bool)
    kept: list[int] = []
    for i in order:
        if not alive[i]:
            continue
        kept.append(int(i))
        alive &= np.max(np.abs(Q - Q[i]), axis=1) > q_dist
    return np.asarray(kept, dtype=np.intp)


def min_distance_filter(Q: ArrayLike, q_dist: float) -> FloatArray:
    """(3.64) in the given order: the solutions of :func:`min_distance_indices`."""
    Q = np.asarray(Q, dtype=float)
    if len(Q) == 0:
        return Q.reshape(0, Q.shape[-1] if Q.ndim == 2 else 0)
    return Q[min_distance_indices(Q, q_dist)]


def dedupe(Q: FloatArray, tol: float = 1e-7) -> FloatArray:
    """Drop solutions within ``tol`` (max norm) of an earlier one."""
    return min_distance_filter(Q, tol)
