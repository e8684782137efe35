"""Compiled kernels of :class:`~cellsvc.planning.collision.CollisionChecker` (engine
"compiled"); the numpy code in ``collision.py`` is the reference they are tested against.

One call per configuration does what ``CollisionChecker._compute`` does in numpy: body poses
from the joint placements, capsule-capsule closest points (Ericson 5.1.9, same formulas and
branch order as ``_segment_closest``) and the bounding-sphere / sphere-box lower bounds of the
other pairs. Pairs whose bound is below the margin are flagged for coal (meshes, boxes, ...
stay with coal). A second call gives the gradients (5.31) of the near pairs from the world
joint Jacobians, so no point Jacobian is built per pair in Python.

Table layouts (built once per checker, see ``CollisionChecker._compiled_tables``):
- ``bodyf`` (B, 26): local pose (16, row-major), bounding-sphere centre (3), capsule p0 (3),
  p1 (3), capsule radius (1); ``bodyi`` (B,): link (-1 = fixed in B).
- ``pairi`` (P, 3): body a, body b, 1 if both are capsules; ``pairf`` (P,): sum of the
  bounding radii.
- ``boxi`` (X, 2): pair index, moving body; ``boxf`` (X, 16): R^T of the fixed box (9),
  its centre (3), half sides (3), bounding radius of the moving body (1).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cellsvc.jit import njit

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_EPS = 1e-12


@njit
def _clip01(x: float) -> float:
    return min(max(x, 0.0), 1.0)


@njit
def narrow_phase(Rs: tuple[FloatArray, ...], ts: tuple[FloatArray, ...], bodyf: FloatArray,
                 bodyi: IntArray, pairi: IntArray, pairf: FloatArray, boxi: IntArray,
                 boxf: FloatArray, margin: float, HR: FloatArray, Ht: FloatArray,
                 d: FloatArray, wit: FloatArray, status: NDArray[np.int8], cidx: IntArray
                 ) -> int:
    """Fill HR, Ht (B, 3, 3), (B, 3) body poses, d (P,) distances (exact for capsule pairs,
    a lower bound for the rest), wit (P, 9) witness p_a, p_b, normal of the near capsule
    pairs and status (P,): 1 near capsule pair (witness set), 2 bound below the margin (coal
    decides), 0 far; cidx[:n] the pairs of status 2, n returned.
    Rs, ts: rotation and translation of the joint placements 1..J-1 (pinocchio's data.oMi
    views); bodies with link -1 are fixed in B."""
    B = bodyf.shape[0]
    P = pairi.shape[0]
    A0 = np.empty((B, 3))
    A1 = np.empty((B, 3))
    C = np.empty((B, 3))
    Lb = np.empty((3, 4))
    for b in range(B):
        link = bodyi[b]
        if link < 0:
            for i in range(3):
                for j in range(4):
                    Lb[i, j] = 1.0 if i == j else 0.0
        else:
            R = Rs[link]
            t = ts[link]
            for i in range(3):
                for j in range(3):
                    Lb[i, j] = R[i, j]
                Lb[i, 3] = t[i]
        # H = L H_local (the bottom row of both is 0 0 0 1)
        for i in range(3):
            for j in range(4):
                v = (Lb[i, 0] * bodyf[b, j] + Lb[i, 1] * bodyf[b, 4 + j]
                     + Lb[i, 2] * bodyf[b, 8 + j])
                if j < 3:
                    HR[b, i, j] = v
                else:
                    Ht[b, i] = v + Lb[i, 3]
        for i in range(3):
            # capsule ends from the link placement, sphere centre from the body pose
            A0[b, i] = (Lb[i, 0] * bodyf[b, 19] + Lb[i, 1] * bodyf[b, 20]
                        + Lb[i, 2] * bodyf[b, 21]) + Lb[i, 3]
            A1[b, i] = (Lb[i, 0] * bodyf[b, 22] + Lb[i, 1] * bodyf[b, 23]
                        + Lb[i, 2] * bodyf[b, 24]) + Lb[i, 3]
            C[b, i] = (HR[b, i, 0] * bodyf[b, 16] + HR[b, i, 1] * bodyf[b, 17]
                       + HR[b, i, 2] * bodyf[b, 18]) + Ht[b, i]
    for k in range(P):
        ia = pairi[k, 0]
        ib = pairi[k, 1]
        if pairi[k, 2] == 1:
            d1x = A1[ia, 0] - A0[ia, 0]
            d1y = A1[ia, 1] - A0[ia, 1]
            d1z = A1[ia, 2] - A0[ia, 2]
            d2x = A1[ib, 0] - A0[ib, 0]
            d2y = A1[ib, 1] - A0[ib, 1]
            d2z = A1[ib, 2] - A0[ib, 2]
            rx = A0[ia, 0] - A0[ib, 0]
            ry = A0[ia, 1] - A0[ib, 1]
            rz = A0[ia, 2] - A0[ib, 2]
            a = d1x * d1x + d1y * d1y + d1z * d1z
            e = d2x * d2x + d2y * d2y + d2z * d2z
            f = d2x * rx + d2y * ry + d2z * rz
            c = d1x * rx + d1y * ry + d1z * rz
            bb = d1x * d2x + d1y * d2y + d1z * d2z
            a_ = max(a, _EPS)
            e_ = max(e, _EPS)
            denom = a * e - bb * bb
            s = _clip01((bb * f - c * e) / max(denom, _EPS)) if denom > _EPS else 0.0
            t = (bb * s + f) / e_
            if t < 0.0:
                s = _clip01(-c / a_)
            elif t > 1.0:
                s = _clip01((bb - c) / a_)
            t = _clip01(t)
            if a <= _EPS:
                s = 0.0
            if e <= _EPS:
                t = 0.0
            c1x = A0[ia, 0] + d1x * s
            c1y = A0[ia, 1] + d1y * s
            c1z = A0[ia, 2] + d1z * s
            c2x = A0[ib, 0] + d2x * t
            c2y = A0[ib, 1] + d2y * t
            c2z = A0[ib, 2] + d2z * t
            vx = c2x - c1x
            vy = c2y - c1y
            vz = c2z - c1z
            dist = math.sqrt(vx * vx + vy * vy + vz * vz)
            dd = dist - bodyf[ia, 25] - bodyf[ib, 25]
            d[k] = dd
            if dd < margin:
                den = max(dist, _EPS)
                wit[k, 0] = c1x
                wit[k, 1] = c1y
                wit[k, 2] = c1z
                wit[k, 3] = c2x
                wit[k, 4] = c2y
                wit[k, 5] = c2z
                wit[k, 6] = vx / den
                wit[k, 7] = vy / den
                wit[k, 8] = vz / den
                status[k] = 1
            else:
                status[k] = 0
        else:
            ux = C[ia, 0] - C[ib, 0]
            uy = C[ia, 1] - C[ib, 1]
            uz = C[ia, 2] - C[ib, 2]
            d[k] = math.sqrt(ux * ux + uy * uy + uz * uz) - pairf[k]
            status[k] = 0
    for x in range(boxi.shape[0]):
        k = boxi[x, 0]
        m = boxi[x, 1]
        px = C[m, 0] - boxf[x, 9]
        py = C[m, 1] - boxf[x, 10]
        pz = C[m, 2] - boxf[x, 11]
        s2 = 0.0
        for i in range(3):
            u = boxf[x, 3 * i] * px + boxf[x, 3 * i + 1] * py + boxf[x, 3 * i + 2] * pz
            o = max(abs(u) - boxf[x, 12 + i], 0.0)
            s2 += o * o
        d[k] = max(d[k], math.sqrt(s2) - boxf[x, 15])
    n_coal = 0
    for k in range(P):
        if pairi[k, 2] != 1 and d[k] < margin:
            status[k] = 2
            cidx[n_coal] = k
            n_coal += 1
    return n_coal


@njit
def gradients(Jw: FloatArray, support: NDArray[np.bool_], plink: IntArray,
              status: NDArray[np.int8], wit: FloatArray, near: IntArray, out: FloatArray
              ) -> int:
    """For the pairs of status 1 (near[:m], ascending; m returned): out[r] = dl/dq (5.31)
    of pair near[r], n^T (J_b(p_b) - J_a(p_a)); the point Jacobian of p on link l is
    J_v - S(p) J_w over the columns of l's support (Jw: pinocchio's world joint Jacobians
    data.J, (6, n)); bodies fixed in B (link -1) contribute nothing."""
    n = Jw.shape[1]
    m = 0
    for k in range(status.shape[0]):
        if status[k] != 1:
            continue
        near[m] = k
        nx = wit[k, 6]
        ny = wit[k, 7]
        nz = wit[k, 8]
        for c in range(n):
            out[m, c] = 0.0
        for side in range(2):
            link = plink[k, side]
            if link < 0:
                continue
            sg = 1.0 if side == 1 else -1.0
            px = wit[k, 3 * side]
            py = wit[k, 3 * side + 1]
            pz = wit[k, 3 * side + 2]
            for c in range(n):
                if not support[link + 1, c]:
                    continue
                wx = Jw[3, c]
                wy = Jw[4, c]
                wz = Jw[5, c]
                jx = Jw[0, c] - (py * wz - pz * wy)
                jy = Jw[1, c] - (pz * wx - px * wz)
                jz = Jw[2, c] - (px * wy - py * wx)
                out[m, c] += sg * (nx * jx + ny * jy + nz * jz)
        m += 1
    return m
