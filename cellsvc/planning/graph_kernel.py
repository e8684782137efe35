"""Compiled ladder DP (``GraphOptions.engine="compiled"``): the whole min-plus pass in one
numba call, the numpy :func:`cellsvc.planning.graph.ladder_dp` kept as the reference.

Per rung pair the edges (||dq||_2 < q_dist) come from a uniform grid over the three joint
coordinates of largest spread in the successor rung (cells >= q_dist wide, so an edge joins
only neighbouring cells: 27 cells per predecessor); each candidate is tested, costed (motion,
deviation rate, optional cap) and folded into the group minimum of its successor at once, so
no edge array is ever built. Predecessors are visited cheapest first, and a successor (or
a whole cell) already holding a value below the predecessor's cost is skipped: with
non-negative edge costs such an edge can neither win nor tie, so the pruning is exact. The
arithmetic is the reference's, term by term (distances as
sqrt of the sequential sum of squares, as the KD-tree computes them; the cost terms in the
reference's order), and the group minimum keeps its tie-break (smallest predecessor index),
so both engines return the same path.
"""

from __future__ import annotations

import math

import numpy as np

from cellsvc.jit import njit

# Grid cells per axis at most (cells are widened beyond q_dist when a rung spans more).
_MAX_CELLS_PER_AXIS = 64
_GRID_AXES = 3


_TWO_PI = 2 * np.pi


@njit
def _wrap(x: float) -> float:
    """``x % (2 pi)`` with numpy's bits (fmod, then + 2 pi if negative), without fmod on
    [-2 pi, 4 pi): fmod is exact, and so is x - 2 pi there (Sterbenz)."""
    if x < -_TWO_PI or x >= 2 * _TWO_PI:  # rare: deviations beyond +-pi
        return x % _TWO_PI
    # selects, no unpredictable branches (free spins land in all three ranges)
    y = x - _TWO_PI if x >= _TWO_PI else x
    return y + _TWO_PI if y < 0.0 else y


@njit
def _rung_pair(Q: np.ndarray, a0: int, a1: int, b0: int, b1: int, cost: np.ndarray,
               pen: np.ndarray, q_dist: float, mw: float, scaled: np.ndarray, n_trans: int,
               ds_k: float,
               w: float, cap: float, rate: bool, use_cap: bool, new: np.ndarray,
               best_i: np.ndarray, order: np.ndarray, cell_start: np.ndarray,
               cell_of: np.ndarray, bq: np.ndarray, bs: np.ndarray, cell_max: np.ndarray,
               prune: bool) -> tuple[int, int, float]:
    """One DP step a-rung -> b-rung: fills new[:nb] (group minimum, inf if unreached) and
    best_i[:nb] (local predecessor, -1); returns (edges, kept edges, smallest edge length)."""
    dof = Q.shape[1]
    nb = b1 - b0
    ga = min(_GRID_AXES, dof)
    # The grid axes: largest spread of the b rung (the order of equal spreads is fixed).
    lo = np.empty(dof)
    hi = np.empty(dof)
    for c in range(dof):
        lo[c] = np.inf
        hi[c] = -np.inf
    for b in range(b0, b1):
        for c in range(dof):
            x = Q[b, c]
            if x < lo[c]:
                lo[c] = x
            if x > hi[c]:
                hi[c] = x
    axes = np.empty(ga, dtype=np.int64)
    used = np.zeros(dof, dtype=np.bool_)
    for g in range(ga):
        best_c = -1
        best_sp = -1.0
        for c in range(dof):
            if not used[c] and hi[c] - lo[c] > best_sp:
                best_sp = hi[c] - lo[c]
                best_c = c
        used[best_c] = True
        axes[g] = best_c
    h = np.empty(ga)
    n = np.empty(ga, dtype=np.int64)
    ncell = 1
    for g in range(ga):
        sp = hi[axes[g]] - lo[axes[g]]
        # A hair wider than q_dist: an edge's coordinates then never land two cells apart
        # by rounding of the cell index.
        h[g] = max(q_dist * (1.0 + 1e-9), sp / (_MAX_CELLS_PER_AXIS - 1))
        n[g] = math.floor(sp / h[g]) + 1
        ncell *= n[g]
    # Counting sort of the b rung by cell.
    for c in range(ncell + 1):
        cell_start[c] = 0
    for b in range(nb):
        cid = 0
        for g in range(ga):
            ic = math.floor((Q[b0 + b, axes[g]] - lo[axes[g]]) / h[g])
            ic = min(max(ic, 0), n[g] - 1)
            cid = cid * n[g] + ic
        cell_of[b] = cid
        cell_start[cid + 1] += 1
    for c in range(ncell):
        cell_start[c + 1] += cell_start[c]
    for b in range(nb):
        cid = cell_of[b]
        order[cell_start[cid]] = b
        cell_start[cid] += 1
    for c in range(ncell, 0, -1):
        cell_start[c] = cell_start[c - 1]
    cell_start[0] = 0
    # The b rung copied in cell order: the candidate loop streams through memory.
    n_dev = scaled.shape[1]
    for p in range(nb):
        b = b0 + order[p]
        for c in range(dof):
            bq[p, c] = Q[b, c]
        if rate:
            for c in range(n_dev):
                bs[p, c] = scaled[b, c]
    qa = np.empty(dof)
    sa = np.empty(6)
    r2 = q_dist * q_dist * (1.0 + 1e-12)  # sqrt(s) < q_dist implies s < r2

    for b in range(nb):
        new[b] = np.inf
        best_i[b] = -1
    # Exact pruning: with non-negative edge costs, an edge from a costs at least cost[a],
    # so a cell whose members all hold a value below cost[a] cannot change (not even by a
    # tie). cell_max: the largest value held in a cell (-inf empty, inf while any member
    # is unreached); predecessors visited cheapest first make the test bite early. The
    # result does not depend on the visiting order (strict minimum, index tie-break).
    for c in range(ncell):
        cell_max[c] = np.inf if cell_start[c + 1] > cell_start[c] else -np.inf
    na = a1 - a0
    a_order = np.argsort(cost[:na])
    n_edges = 0
    n_kept = 0
    vmin = np.inf
    ca = np.empty(ga, dtype=np.int64)
    clo = np.empty(3, dtype=np.int64)
    chi = np.empty(3, dtype=np.int64)
    n1 = n[1] if ga > 1 else 1
    n2 = n[2] if ga > 2 else 1
    for oa in range(na):
        ia = a_order[oa]
        ci = cost[ia]
        if not math.isfinite(ci):
            break  # sorted: the rest is unreached too
        a = a0 + ia
        empty = False
        for g in range(ga):
            x = (Q[a, axes[g]] - lo[axes[g]]) / h[g]
            if x < -1.0 or x >= n[g] + 1.0:
                empty = True  # farther than one cell from every b node on this axis
                break
            ca[g] = math.floor(x)
        if empty:
            continue
        for c in range(dof):
            qa[c] = Q[a, c]
        if rate:
            for c in range(n_dev):
                sa[c] = scaled[a, c]
        for g in range(3):
            if g < ga:
                clo[g] = max(ca[g] - 1, 0)
                chi[g] = min(ca[g] + 1, n[g] - 1)
            else:
                clo[g] = 0
                chi[g] = 0
        for c0 in range(clo[0], chi[0] + 1):
            for c1 in range(clo[1], chi[1] + 1):
                for c2 in range(clo[2], chi[2] + 1):
                    cid = (c0 * n1 + c1) * n2 + c2
                    if prune and ci > cell_max[cid]:
                        continue
                    grow = False
                    for p in range(cell_start[cid], cell_start[cid + 1]):
                        jb = order[p]
                        if prune and ci > new[jb]:
                            continue  # the same test for one successor
                        s = 0.0
                        for c in range(dof):
                            t = qa[c] - bq[p, c]
                            s += t * t
                        if s >= r2:
                            continue
                        v = math.sqrt(s)
                        if not v < q_dist:
                            continue
                        n_edges += 1
                        if v < vmin:
                            vmin = v
                        tot = ci + mw * v
                        if rate:
                            if prune and tot > new[jb]:
                                continue  # loses whatever its rate cost (new[jb] is finite)
                            step2 = 0.0
                            for c in range(n_trans):
                                d = bs[p, c] - sa[c]
                                step2 += d * d
                            for c in range(n_trans, n_dev):
                                d = _wrap((bs[p, c] - sa[c]) + np.pi) - np.pi
                                step2 += d * d
                            if use_cap and not math.sqrt(step2) <= cap * ds_k + 1e-12:
                                continue
                            tot = tot + w * step2 / ds_k
                        n_kept += 1
                        # Group minimum; ties -> smallest predecessor index (the reference's).
                        if tot < new[jb]:
                            if new[jb] == cell_max[cid]:
                                grow = True  # the cell's largest value fell: recompute
                            new[jb] = tot
                            best_i[jb] = ia
                        elif tot == new[jb] and ia < best_i[jb]:
                            best_i[jb] = ia
                    if grow:
                        m = -np.inf
                        for p in range(cell_start[cid], cell_start[cid + 1]):
                            m = max(m, new[order[p]])
                        cell_max[cid] = m
    return n_edges, n_kept, vmin


@njit
def rung_pair_pull(Q: np.ndarray, a0: int, a1: int, b0: int, jlo: int, jhi: int,
                   cost: np.ndarray, q_dist: float, mw: float, scaled: np.ndarray,
                   n_trans: int, ds_k: float, w: float, cap: float, rate: bool, use_cap: bool,
                   new: np.ndarray, best_i: np.ndarray, order: np.ndarray,
                   cell_start: np.ndarray, cell_of: np.ndarray, aq: np.ndarray,
                   as_: np.ndarray, prune: bool) -> tuple[int, int, float]:
    """One DP step for the successors b0 + [jlo, jhi) (a thread's share; buffers its own):
    the reached predecessors in a grid (cells >= q_dist on the three axes of largest
    spread), cheapest first in every cell, so a cell's scan stops at the first predecessor
    dearer than b's best so far (edge costs >= 0: it can neither win nor tie). Writes
    new[jlo:jhi], best_i[jlo:jhi]; returns (edges, kept edges, smallest edge length)."""
    dof = Q.shape[1]
    na = a1 - a0
    ga = min(_GRID_AXES, dof)
    a_order = np.argsort(cost[:na])  # unreached (inf) last
    n_alive = 0
    while n_alive < na and math.isfinite(cost[a_order[n_alive]]):
        n_alive += 1
    if n_alive == 0:
        for jb in range(jlo, jhi):
            new[jb] = np.inf
            best_i[jb] = -1
        return 0, 0, np.inf
    lo = np.empty(dof)
    hi = np.empty(dof)
    for c in range(dof):
        lo[c] = np.inf
        hi[c] = -np.inf
    for o in range(n_alive):
        a = a0 + a_order[o]
        for c in range(dof):
            x = Q[a, c]
            if x < lo[c]:
                lo[c] = x
            if x > hi[c]:
                hi[c] = x
    axes = np.zeros(3, dtype=np.int64)
    used = np.zeros(dof, dtype=np.bool_)
    for g in range(ga):
        best_c = -1
        best_sp = -1.0
        for c in range(dof):
            if not used[c] and hi[c] - lo[c] > best_sp:
                best_sp = hi[c] - lo[c]
                best_c = c
        used[best_c] = True
        axes[g] = best_c
    h = np.ones(3)
    n = np.ones(3, dtype=np.int64)
    ncell = 1
    for g in range(ga):
        sp = hi[axes[g]] - lo[axes[g]]
        h[g] = max(q_dist * (1.0 + 1e-9), sp / (_MAX_CELLS_PER_AXIS - 1))
        n[g] = math.floor(sp / h[g]) + 1
        ncell *= n[g]
    # Stable counting sort of the cost-sorted predecessors by cell: cheapest first per cell.
    for c in range(ncell + 1):
        cell_start[c] = 0
    for o in range(n_alive):
        a = a0 + a_order[o]
        cid = 0
        for g in range(ga):
            ic = math.floor((Q[a, axes[g]] - lo[axes[g]]) / h[g])
            ic = min(max(ic, 0), n[g] - 1)
            cid = cid * n[g] + ic
        cell_of[o] = cid
        cell_start[cid + 1] += 1
    for c in range(ncell):
        cell_start[c + 1] += cell_start[c]
    for o in range(n_alive):
        cid = cell_of[o]
        order[cell_start[cid]] = a_order[o]
        cell_start[cid] += 1
    for c in range(ncell, 0, -1):
        cell_start[c] = cell_start[c - 1]
    cell_start[0] = 0
    n_dev = scaled.shape[1]
    for p in range(n_alive):
        a = a0 + order[p]
        for c in range(dof):
            aq[p, c] = Q[a, c]
        if rate:
            for c in range(n_dev):
                as_[p, c] = scaled[a, c]
    qb = np.empty(dof)
    sb = np.empty(6)
    r2 = q_dist * q_dist * (1.0 + 1e-12)  # sqrt(s) < q_dist implies s < r2
    n_edges = 0
    n_kept = 0
    vmin = np.inf
    ca = np.zeros(3, dtype=np.int64)
    clo = np.zeros(3, dtype=np.int64)
    chi = np.zeros(3, dtype=np.int64)
    for jb in range(jlo, jhi):
        b = b0 + jb
        best = np.inf
        bi = -1
        empty = n_alive == 0
        for g in range(ga):
            x = (Q[b, axes[g]] - lo[axes[g]]) / h[g]
            if x < -1.0 or x >= n[g] + 1.0:
                empty = True  # farther than one cell from every predecessor on this axis
                break
            ca[g] = math.floor(x)
        if not empty:
            for c in range(dof):
                qb[c] = Q[b, c]
            if rate:
                for c in range(n_dev):
                    sb[c] = scaled[b, c]
            for g in range(ga):
                clo[g] = max(ca[g] - 1, 0)
                chi[g] = min(ca[g] + 1, n[g] - 1)
            for c0 in range(clo[0], chi[0] + 1):
                for c1 in range(clo[1], chi[1] + 1):
                    for c2 in range(clo[2], chi[2] + 1):
                        cid = (c0 * n[1] + c1) * n[2] + c2
                        for p in range(cell_start[cid], cell_start[cid + 1]):
                            ia = order[p]
                            ci = cost[ia]
                            if prune and ci > best:
                                break  # the rest of the cell is dearer still
                            s = 0.0
                            for c in range(dof):
                                t = aq[p, c] - qb[c]
                                s += t * t
                            if s >= r2:
                                continue
                            v = math.sqrt(s)
                            if not v < q_dist:
                                continue
                            n_edges += 1
                            if v < vmin:
                                vmin = v
                            tot = ci + mw * v
                            if rate:
                                if prune and tot > best:
                                    continue  # loses whatever its rate cost
                                step2 = 0.0
                                for c in range(n_trans):
                                    d = sb[c] - as_[p, c]
                                    step2 += d * d
                                for c in range(n_trans, n_dev):
                                    d = _wrap((sb[c] - as_[p, c]) + np.pi) - np.pi
                                    step2 += d * d
                                if use_cap and not math.sqrt(step2) <= cap * ds_k + 1e-12:
                                    continue
                                tot = tot + w * step2 / ds_k
                            n_kept += 1
                            # Minimum; ties -> smallest predecessor index (the reference's).
                            if tot < best or (tot == best and ia < bi):
                                best = tot
                                bi = ia
        new[jb] = best
        best_i[jb] = bi
    return n_edges, n_kept, vmin


@njit
def ladder_dp_kernel(Q: np.ndarray, pen: np.ndarray, offsets: np.ndarray, q_dist: float,
                     mw: float, scaled: np.ndarray, n_trans: int, ds: np.ndarray, w: float,
                     cap: float,
                     rate: bool, use_cap: bool, back: np.ndarray, last_cost: np.ndarray
                     ) -> tuple[int, int, float, int]:
    """The DP over all rungs. Fills back (global predecessor, -1) and last_cost (cost of
    the last rung processed). Returns (status, last pose reached, smallest edge length,
    arg-min of the last rung): status 0 done, 1 no edge into rung k (the caller measures
    the gap), 2 every edge dropped by the cap."""
    K = offsets.shape[0] - 1
    nmax = 0
    for k in range(K):
        nmax = max(nmax, offsets[k + 1] - offsets[k])
    cost = np.empty(nmax)
    new = np.empty(nmax)
    best_i = np.empty(nmax, dtype=np.int64)
    order = np.empty(nmax, dtype=np.int64)
    cell_of = np.empty(nmax, dtype=np.int64)
    cell_start = np.empty(_MAX_CELLS_PER_AXIS ** _GRID_AXES + 1, dtype=np.int64)
    bq = np.empty((nmax, Q.shape[1]))
    bs = np.empty((nmax, 6))
    cell_max = np.empty(_MAX_CELLS_PER_AXIS ** _GRID_AXES)
    prune = mw >= 0.0 and w >= 0.0  # edge costs >= 0: the cell test is exact
    for m in range(back.shape[0]):
        back[m] = -1
    n0 = offsets[1] - offsets[0]
    for b in range(n0):
        cost[b] = float(pen[offsets[0] + b])
    for k in range(1, K):
        a0, b0, b1 = offsets[k - 1], offsets[k], offsets[k + 1]
        ds_k = ds[k - 1] if rate else 1.0
        ne, nk, vmin = _rung_pair(Q, a0, b0, b0, b1, cost, pen, q_dist, mw, scaled, n_trans,
                                  ds_k, w,
                                  cap, rate, use_cap, new, best_i, order, cell_start, cell_of,
                                  bq, bs, cell_max, prune)
        if ne == 0 or nk == 0:
            for a in range(b0 - a0):
                last_cost[a] = cost[a]
            return (1 if ne == 0 else 2), k - 1, vmin, -1
        for b in range(b1 - b0):
            if best_i[b] >= 0:
                back[b0 + b] = a0 + best_i[b]
            cost[b] = new[b] + pen[b0 + b]
    nl = offsets[K] - offsets[K - 1]
    jbest = 0
    for b in range(nl):
        last_cost[b] = cost[b]
        if cost[b] < cost[jbest]:
            jbest = b
    return 0, K - 1, 0.0, jbest


@njit
def _point_box(a0: np.ndarray, d: np.ndarray, h: np.ndarray, s: float) -> float:
    """Distance of the point a0 + s d (box coordinates) to the box of half sides h."""
    acc = 0.0
    for c in range(3):
        e = abs(a0[c] + s * d[c]) - h[c]
        if e > 0.0:
            acc += e * e
    return math.sqrt(acc)


@njit
def segment_box_distance_kernel(P0: np.ndarray, P1: np.ndarray, R: np.ndarray, t: np.ndarray,
                                h: np.ndarray, iters: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`cellsvc.planning.graph._segment_box_distance` row by row (same golden-section
    steps, no temporaries): lower and upper bounds of the segment-box distances."""
    n = P0.shape[0]
    lower = np.empty(n)
    upper = np.empty(n)
    a0 = np.empty(3)
    d = np.empty(3)
    for r in range(n):
        lower[r], upper[r] = _seg_box_one(P0[r], P1[r], R, t, h, iters, a0, d)
    return lower, upper


# Joint kinds of :func:`node_bounds_kernel` (cellsvc.kinematics.batch.fk_stack's set).
JOINT_RX, JOINT_RY, JOINT_RZ, JOINT_R_AXIS, JOINT_P_AXIS = 0, 1, 2, 3, 4


@njit
def _seg_box_one(P0: np.ndarray, P1: np.ndarray, R: np.ndarray, t: np.ndarray, h: np.ndarray,
                 iters: int, a0: np.ndarray, d: np.ndarray) -> tuple[float, float]:
    """One row of :func:`segment_box_distance_kernel` (a0, d: scratch (3,))."""
    for c in range(3):  # box coordinates: (P - t) @ R
        a0[c] = ((P0[0] - t[0]) * R[0, c] + (P0[1] - t[1]) * R[1, c]
                 + (P0[2] - t[2]) * R[2, c])
        d[c] = ((P1[0] - P0[0]) * R[0, c] + (P1[1] - P0[1]) * R[1, c]
                + (P1[2] - P0[2]) * R[2, c])
    L = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    g = (math.sqrt(5.0) - 1.0) / 2.0
    lo = 0.0
    hi = 1.0
    x1 = hi - g * (hi - lo)
    x2 = lo + g * (hi - lo)
    f1 = _point_box(a0, d, h, x1)
    f2 = _point_box(a0, d, h, x2)
    for _ in range(iters):
        # Convex f and f1 <= f2: a minimiser lies in [lo, x2] (else in [x1, hi]).
        if f1 <= f2:
            hi = x2
            x2 = x1
            x1 = hi - g * (hi - lo)
            f2 = f1
            f1 = _point_box(a0, d, h, x1)
        else:
            lo = x1
            x1 = x2
            x2 = lo + g * (hi - lo)
            f1 = f2
            f2 = _point_box(a0, d, h, x2)
    best = min(f1, f2, _point_box(a0, d, h, 0.0), _point_box(a0, d, h, 1.0))
    return best - L * (hi - lo), best


@njit
def node_bounds_kernel(Q: np.ndarray, idx_q: np.ndarray, parent: np.ndarray,
                       kind: np.ndarray, MR: np.ndarray, Mt: np.ndarray, axis: np.ndarray,
                       m_link: np.ndarray, m_c: np.ndarray, m_r: np.ndarray,
                       m_seg: np.ndarray, m_seg0: np.ndarray, m_seg1: np.ndarray,
                       m_segr: np.ndarray, f_box: np.ndarray, f_link: np.ndarray,
                       f_c: np.ndarray, f_r: np.ndarray, f_R: np.ndarray, f_t: np.ndarray,
                       f_h: np.ndarray, margin: float, iters: int
                       ) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`cellsvc.planning.graph.NodeCollisionFilter.bounds` node by node: forward
    kinematics of the joint chain (fk_stack's), then per (moving, fixed) pair the bounding
    sphere bound and, for a capsule near a box, the segment-box bounds. Returns (lb, ub)."""
    n = Q.shape[0]
    nj = parent.shape[0]
    lb = np.empty(n)
    ub = np.empty(n)
    R = np.empty((nj, 3, 3))
    t = np.empty((nj, 3))
    RpM = np.empty((3, 3))
    K = np.empty((3, 3))
    Ra = np.empty((3, 3))
    cm = np.empty(3)
    cf = np.empty(3)
    P0 = np.empty(3)
    P1 = np.empty(3)
    a0 = np.empty(3)
    dd = np.empty(3)
    for r in range(n):
        for i in range(3):
            t[0, i] = 0.0
            for j in range(3):
                R[0, i, j] = 1.0 if i == j else 0.0
        for jn in range(1, nj):
            p = parent[jn]
            for i in range(3):
                t[jn, i] = t[p, i] + (R[p, i, 0] * Mt[jn, 0] + R[p, i, 1] * Mt[jn, 1]
                                      + R[p, i, 2] * Mt[jn, 2])
                for j in range(3):
                    RpM[i, j] = (R[p, i, 0] * MR[jn, 0, j] + R[p, i, 1] * MR[jn, 1, j]
                                 + R[p, i, 2] * MR[jn, 2, j])
            k = kind[jn]
            qi = Q[r, idx_q[jn]]
            if k <= JOINT_RZ:
                c, s = math.cos(qi), math.sin(qi)
                i1, i2 = (k + 1) % 3, (k + 2) % 3
                for i in range(3):
                    R[jn, i, k] = RpM[i, k]
                    R[jn, i, i1] = c * RpM[i, i1] + s * RpM[i, i2]
                    R[jn, i, i2] = c * RpM[i, i2] - s * RpM[i, i1]
            elif k == JOINT_R_AXIS:
                # Rodrigues: I + s K + (1 - c) K K, K = skew(axis)
                ax, ay, az = axis[jn, 0], axis[jn, 1], axis[jn, 2]
                K[0, 0], K[0, 1], K[0, 2] = 0.0, -az, ay
                K[1, 0], K[1, 1], K[1, 2] = az, 0.0, -ax
                K[2, 0], K[2, 1], K[2, 2] = -ay, ax, 0.0
                c, s = math.cos(qi), math.sin(qi)
                for i in range(3):
                    for j in range(3):
                        kk = K[i, 0] * K[0, j] + K[i, 1] * K[1, j] + K[i, 2] * K[2, j]
                        Ra[i, j] = (1.0 if i == j else 0.0) + s * K[i, j] + (1.0 - c) * kk
                for i in range(3):
                    for j in range(3):
                        R[jn, i, j] = (RpM[i, 0] * Ra[0, j] + RpM[i, 1] * Ra[1, j]
                                       + RpM[i, 2] * Ra[2, j])
            else:  # prismatic along axis
                for i in range(3):
                    for j in range(3):
                        R[jn, i, j] = RpM[i, j]
                    t[jn, i] += (RpM[i, 0] * axis[jn, 0] + RpM[i, 1] * axis[jn, 1]
                                 + RpM[i, 2] * axis[jn, 2]) * qi
        lo_r = np.inf
        up_r = np.inf
        for pi in range(m_link.shape[0]):
            lm = m_link[pi] + 1
            for i in range(3):
                cm[i] = (R[lm, i, 0] * m_c[pi, 0] + R[lm, i, 1] * m_c[pi, 1]
                         + R[lm, i, 2] * m_c[pi, 2] + t[lm, i])
            if f_box[pi]:
                acc = 0.0
                for c3 in range(3):
                    e = abs((cm[0] - f_t[pi, 0]) * f_R[pi, 0, c3]
                            + (cm[1] - f_t[pi, 1]) * f_R[pi, 1, c3]
                            + (cm[2] - f_t[pi, 2]) * f_R[pi, 2, c3]) - f_h[pi, c3]
                    if e > 0.0:
                        acc += e * e
                d = math.sqrt(acc) - m_r[pi]
                if m_seg[pi] and d <= margin:
                    for i in range(3):
                        P0[i] = (R[lm, i, 0] * m_seg0[pi, 0] + R[lm, i, 1] * m_seg0[pi, 1]
                                 + R[lm, i, 2] * m_seg0[pi, 2] + t[lm, i])
                        P1[i] = (R[lm, i, 0] * m_seg1[pi, 0] + R[lm, i, 1] * m_seg1[pi, 1]
                                 + R[lm, i, 2] * m_seg1[pi, 2] + t[lm, i])
                    lo_d, up_d = _seg_box_one(P0, P1, f_R[pi], f_t[pi], f_h[pi], iters,
                                              a0, dd)
                    d = max(d, lo_d - m_segr[pi])
                    up_r = min(up_r, up_d - m_segr[pi])
            else:
                lf = f_link[pi]
                for i in range(3):
                    if lf < 0:
                        cf[i] = f_c[pi, i]
                    else:
                        cf[i] = (R[lf + 1, i, 0] * f_c[pi, 0] + R[lf + 1, i, 1] * f_c[pi, 1]
                                 + R[lf + 1, i, 2] * f_c[pi, 2] + t[lf + 1, i])
                acc = 0.0
                for i in range(3):
                    e = cm[i] - cf[i]
                    acc += e * e
                d = math.sqrt(acc) - m_r[pi] - f_r[pi]
            lo_r = min(lo_r, d)
        lb[r] = lo_r
        ub[r] = up_r
    return lb, ub
