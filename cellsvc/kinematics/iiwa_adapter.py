"""Plug :func:`cellsvc.kinematics.iiwa_ik.iiwa_ik` into ``RobotModel.ik`` / ``ik_batch``.

The arm angle psi is sampled on a uniform grid (``psi_step``, default 5 deg -> 72 values);
all branches within limits are returned for every grid value, then exact duplicates
(degenerate poses where different psi give the same q) are dropped.
"""

from __future__ import annotations

import numpy as np

from cellsvc.kinematics.robot import FloatArray, IKBatchFn

DEFAULT_PSI_STEP = np.deg2rad(5.0)
_DUP_TOL = 1e-9
_DEGENERATE = 1e-6


def _dedupe_rows(Q: FloatArray) -> FloatArray:
    """Drop rows within _DUP_TOL (max norm) of an earlier row; O(k log k)."""
    keep = _dedupe_mask(Q)
    return Q if keep is None else Q[keep]


def _dedupe_mask(Q: FloatArray) -> np.ndarray | None:
    """The rows :func:`_dedupe_rows` keeps (None: all)."""
    if len(Q) < 2:
        return None
    # Near-duplicates have near-equal keys, so they are neighbours after sorting.
    key = Q @ np.array([1.0, 0.731, 0.537, 0.389, 0.283, 0.197, 0.131])
    order = np.argsort(key, kind="stable")
    close = np.flatnonzero(np.diff(key[order]) < 8 * _DUP_TOL)
    if close.size == 0:
        return None
    drop = [int(order[i + 1]) for i in close
            if np.max(np.abs(Q[order[i + 1]] - Q[order[i]])) < _DUP_TOL]
    if not drop:
        return None
    keep = np.ones(len(Q), dtype=bool)
    keep[drop] = False
    return keep


def make_iiwa_solver(*, d_bs: float, d_se: float, d_ew: float, d_wf: float,
                     q_min: FloatArray, q_max: FloatArray) -> IKBatchFn:
    from cellsvc.kinematics.iiwa_ik import iiwa_ik, iiwa_ik_flat, iiwa_psi_grid

    grids: dict[float, FloatArray] = {}

    def solve(H: FloatArray, psi_step: float | None) -> list[FloatArray]:
        step = DEFAULT_PSI_STEP if psi_step is None else float(psi_step)
        psis = grids.get(step)
        if psis is None:
            psis = grids.setdefault(step, iiwa_psi_grid(step))
        res = iiwa_ik(H, psis, d_bs=d_bs, d_se=d_se, d_ew=d_ew, d_wf=d_wf,
                      q_min=q_min, q_max=q_max)
        out = [r.q for r in res]
        # Different grid values can only give the same q at degenerate poses (q2, q4 or
        # q6 at 0 -- their ranges are +-120 deg: a sum of two joints is fixed, or the elbow
        # circle collapses); dedupe only those poses. One vectorised pass finds them.
        counts = np.fromiter((len(x) for x in out), dtype=np.intp, count=len(out))
        if counts.sum() == 0:
            return out
        allq = np.concatenate(out)
        # (column-wise: a reduction over a short strided axis is slow in numpy)
        bad = np.abs(allq[:, 1]) < _DEGENERATE
        bad |= np.abs(allq[:, 3]) < _DEGENERATE
        bad |= np.abs(allq[:, 5]) < _DEGENERATE
        if np.any(bad):
            csum = np.concatenate([[0], np.cumsum(bad)])
            ends = np.cumsum(counts)
            flagged = np.flatnonzero(csum[ends] - csum[ends - counts] > 0)
            for i in flagged:
                out[i] = _dedupe_rows(out[i])
        return out

    def flat(H: FloatArray, psi_step: float | None) -> tuple[FloatArray, np.ndarray]:
        """``solve`` as one array (pose-major, same rows) and the counts per pose."""
        step = DEFAULT_PSI_STEP if psi_step is None else float(psi_step)
        psis = grids.get(step)
        if psis is None:
            psis = grids.setdefault(step, iiwa_psi_grid(step))
        allq, counts = iiwa_ik_flat(H, psis, d_bs=d_bs, d_se=d_se, d_ew=d_ew, d_wf=d_wf,
                                    q_min=q_min, q_max=q_max)
        if not len(allq):
            return allq, counts
        bad = np.abs(allq[:, 1]) < _DEGENERATE
        bad |= np.abs(allq[:, 3]) < _DEGENERATE
        bad |= np.abs(allq[:, 5]) < _DEGENERATE
        if not np.any(bad):
            return allq, counts
        csum = np.concatenate([[0], np.cumsum(bad)])
        ends = np.cumsum(counts)
        flagged = np.flatnonzero(csum[ends] - csum[ends - counts] > 0)
        keep = np.ones(len(allq), dtype=bool)
        counts = counts.copy()
        for i in flagged:
            b0 = int(ends[i] - counts[i])
            km = _dedupe_mask(allq[b0:int(ends[i])])
            if km is not None:
                keep[b0:int(ends[i])] = km
                counts[i] = int(km.sum())
        return allq[keep], counts

    solve.flat = flat  # type: ignore[attr-defined]
    return solve
