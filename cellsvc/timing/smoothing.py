"""Joint-path preparation for TOPPRA: merge near-duplicates, fit a smooth spline within a
tolerance, parametrise by (joint-space) arc length.

Why: IK-level noise (1e-4 rad) on a dense path makes an interpolating spline's curvature
q''(s) explode; TOPPRA then crawls (the acceleration constraint q' s_dd + q'' s_d^2 bounds
s_d by sqrt(a / |q''|)) and still overshoots between grid points. A penalised cubic B-spline
(P-spline, Eilers & Marx) fitted with the largest smoothing weight whose maximum deviation
from every waypoint stays within ``tolerance`` removes the noise and keeps the geometry.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.interpolate import BSpline, CubicSpline
from scipy.linalg import solveh_banded
from toppra.interpolator import AbstractGeometricPath

_DEG = 3
_ENDPOINT_WEIGHT = 1e6  # pins the fit to the first and last waypoint (chain boundary states)


class JointPath(AbstractGeometricPath):
    """A C2 cubic spline q(s) over s in [0, length] (toppra geometric path interface)."""

    def __init__(self, spline: BSpline | CubicSpline, length: float, dof: int) -> None:
        self._spl = spline
        self._d1 = spline.derivative(1)
        self._d2 = spline.derivative(2)
        self._length = float(length)
        self._dof = dof

    def __call__(self, path_positions: float | np.ndarray, order: int = 0) -> np.ndarray:
        s = np.clip(path_positions, 0.0, self._length)
        if order == 0:
            return np.asarray(self._spl(s))
        if order == 1:
            return np.asarray(self._d1(s))
        if order == 2:
            return np.asarray(self._d2(s))
        raise ValueError(f"order {order} not supported")

    @property
    def dof(self) -> int:
        return self._dof

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([0.0, self._length])

    @property
    def length(self) -> float:
        return self._length


@dataclass
class FittedPath:
    path: JointPath
    s_waypoints: np.ndarray  # (n,) path parameter of every input waypoint (merged ones share)
    n_input: int
    n_unique: int
    max_deviation: float  # max |q_fit(s_k) - q_k| over all waypoints and joints, rad
    method: str  # "line" | "interpolating" | "smoothing"
    smoothing_weight: float
    knots: int

    def report(self) -> dict[str, float | int | str]:
        return {
            "n_waypoints": self.n_input,
            "n_unique": self.n_unique,
            "fit": self.method,
            "fit_max_deviation_rad": float(self.max_deviation),
            "fit_knots": int(self.knots),
            "path_length_rad": float(self.path.length),
        }


def merge_near_duplicates(q: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Decimate waypoints closer than ``eps`` (rad) along the path.

    A row is kept when the cumulative inf-norm path length since the start crosses the next
    multiple of ``eps`` (a dropped row is then less than ``eps`` from the kept row it is
    merged into), unless it is within ``eps / 2`` of the previous kept row. Vectorised
    (dense paths have 10^4..10^5 rows). Returns the kept rows and, for every input row,
    the index of its representative. The first and last waypoints are always kept.
    """
    n = len(q)
    if n == 1:
        return q, np.zeros(1, dtype=int)
    steps = np.max(np.abs(np.diff(q, axis=0)), axis=1)
    if np.all(steps > eps):
        return q, np.arange(n)  # common case: nothing to merge
    cum = np.concatenate([[0.0], np.cumsum(steps)])
    cell = np.floor(cum / eps)
    keep = np.concatenate([[0], np.nonzero(np.diff(cell) > 0)[0] + 1])
    # a crossing made by a tiny (noise) step keeps a near-duplicate: drop those
    if len(keep) > 2:
        d = np.max(np.abs(q[keep[1:]] - q[keep[:-1]]), axis=1)
        drop = np.nonzero(d < 0.5 * eps)[0] + 1
        keep = np.delete(keep, drop[drop < len(keep) - 1])
    if keep[-1] != n - 1:
        if len(keep) > 1:
            keep[-1] = n - 1  # the end state matters more than its close predecessor
        elif cum[-1] > 0:
            keep = np.array([0, n - 1])
    if len(keep) > 2 and np.max(np.abs(q[keep[-1]] - q[keep[-2]])) < 1e-12:
        keep = np.delete(keep, -2)
    rep = np.searchsorted(keep, np.arange(n), side="right") - 1
    return q[keep], rep


def noise_level(q: np.ndarray) -> float:
    """Robust estimate of white noise on the waypoints (rad), 0 if the path looks clean.

    Per joint, the MAD of the third differences: for a smooth densely sampled path they are
    ~ (d3q/ds3) h^3 (tiny); for independent noise of standard deviation sigma their standard
    deviation is sqrt(20) sigma. A joint counts as noisy only if its fourth differences are
    larger than its third (white noise: ratio sqrt(70/20) = 1.87; a smooth or merely sparse
    path: ratio ~ h << 1), so sparse clean paths are not mistaken for noisy ones.
    """
    if len(q) < 10:
        return 0.0
    m3 = np.median(np.abs(np.diff(q, 3, axis=0)), axis=0)
    m4 = np.median(np.abs(np.diff(q, 4, axis=0)), axis=0)
    noisy = m4 > 1.2 * m3
    if not noisy.any():
        return 0.0
    return float(np.max(m3[noisy]) / 0.6745 / np.sqrt(20.0))


def _banded_upper(m: sp.spmatrix, bw: int) -> np.ndarray:
    """Symmetric sparse matrix -> LAPACK upper banded storage (bw super-diagonals)."""
    n = m.shape[0]
    ab = np.zeros((bw + 1, n))
    m = m.tocsr()
    for d in range(bw + 1):
        diag = m.diagonal(d)
        ab[bw - d, d:] = diag
    return ab


def _chord(q: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))])


def _arc_length_spline(spl: BSpline | CubicSpline, u_end: float, n: int) -> tuple[np.ndarray,
                                                                                  np.ndarray]:
    """Arc length L(u) of the fitted curve on a dense u grid (trapezoid on |q'(u)|)."""
    u = np.linspace(0.0, u_end, n)
    speed = np.linalg.norm(spl.derivative(1)(u), axis=1)
    L = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(u))])
    return u, L


def auto_tolerance(q: np.ndarray, base: float) -> tuple[float, float]:
    """Default tolerance: ``base``, raised to 5x the estimated waypoint noise (<= 1e-3 rad).

    A fit can only remove noise if the tolerance exceeds the noise's extremes (~4 sigma on a
    few thousand samples); below that it must chase outliers and the curvature stays high.
    Returns (tolerance, noise estimate).
    """
    sigma = noise_level(q)
    return float(min(max(base, 5.0 * sigma), max(base, 1e-3))), sigma


def fit_joint_path(q: np.ndarray, tolerance: float, *, max_knots: int = 4000) -> FittedPath:
    """Fit q (n, dof) with a C2 cubic spline within ``tolerance`` (rad, inf-norm), s = arc length.

    ``tolerance == 0`` interpolates the merged waypoints exactly.
    """
    n, dof = q.shape
    eps = 0.25 * tolerance if tolerance > 0 else 1e-9
    qu, rep = merge_near_duplicates(q, eps)
    m = len(qu)
    if m < 2:
        raise ValueError("zero-length path")
    u = _chord(qu)
    if u[-1] <= 0:
        raise ValueError("zero-length path")

    spl: BSpline | CubicSpline
    method = "smoothing"
    weight = 0.0
    knots = 0
    if m == 2:
        spl = CubicSpline(u, qu, bc_type=((2, np.zeros(dof)), (2, np.zeros(dof))))
        method, knots = "line", 2
    elif tolerance <= 0 or m < 8 or noise_level(qu) <= tolerance / 30:
        # exact (or clean relative to the tolerance): interpolate, no deformation
        spl = CubicSpline(u, qu, bc_type="not-a-knot")
        method, knots = "interpolating", m
    else:
        spl_s = None
        for n_int in sorted({max(4, min(m // 4, max_knots)), max(4, min(m // 2, max_knots)),
                             min(m - 1, max_knots), m - 1}):
            spl_s = _pspline_within(u, qu, q, rep, tolerance, n_int)
            if spl_s is not None:
                break
        if spl_s is None:
            spl = CubicSpline(u, qu, bc_type="not-a-knot")
            method, knots = "interpolating", m
        else:
            spl, weight = spl_s
            knots = len(spl.t) - 2 * _DEG

    if method != "smoothing":
        # interpolating the waypoints: chord length already is the arc length up to O(h^2)
        s_way = u[rep]
        dev = float(np.max(np.abs(spl(s_way) - q)))
        return FittedPath(JointPath(spl, float(u[-1]), dof), s_way, n, m, dev, method,
                          weight, knots)
    # Re-parametrise by the arc length of the fitted curve (the chord length of noisy
    # waypoints overstates it unevenly): s(u) monotone, q(s) = fit(u(s)), |q'(s)| = 1,
    # which conditions TOPPRA's grid and keeps it evenly spaced.
    n_dense = max(1000, 4 * knots)
    ug, L = _arc_length_spline(spl, u[-1], n_dense)
    length = float(L[-1])
    s_dense = np.linspace(0.0, length, n_dense)
    u_of_s = np.interp(s_dense, L, ug)
    final = CubicSpline(s_dense, spl(u_of_s), bc_type="not-a-knot")
    s_way = np.interp(u[rep], ug, L)
    dev = float(np.max(np.abs(final(s_way) - q)))
    return FittedPath(JointPath(final, length, dof), s_way, n, m, dev, method, weight, knots)


def _pspline_within(u: np.ndarray, qu: np.ndarray, q_all: np.ndarray, rep: np.ndarray,
                    tol: float, n_int: int) -> tuple[BSpline, float] | None:
    """Smoothest P-spline whose deviation from every waypoint is <= 0.9 tol (per joint).

    A cubic B-spline with ``n_int`` knot intervals uniform in chord length and a strong
    second-order difference penalty (discrete curvature energy) is fitted; waypoints that
    end up outside the tolerance get their weight raised and the fit is repeated
    (iteratively reweighted least squares). This pulls the curve to outliers over a wide
    stretch instead of lowering the smoothing everywhere, which is what keeps the
    curvature (and TOPPRA's speed) close to that of the noise-free path. One weight per
    waypoint (its worst joint decides), so every solve is one banded Cholesky with dof
    right-hand sides. Tried from the strongest penalty down.
    """
    m = len(qu)
    n_int = max(int(n_int), 4)
    t = np.concatenate([np.full(_DEG, u[0]), np.linspace(u[0], u[-1], n_int + 1),
                        np.full(_DEG, u[-1])])
    nb = len(t) - _DEG - 1
    B = BSpline.design_matrix(u, t, _DEG).tocsr()
    if not np.all(np.diff(B.indptr) == _DEG + 1):
        return None
    vals = B.data.reshape(m, _DEG + 1)
    j0 = B.indices.reshape(m, _DEG + 1)[:, 0]
    D = sp.diags([np.ones(nb - 2), -2 * np.ones(nb - 2), np.ones(nb - 2)], [0, 1, 2],
                 shape=(nb - 2, nb))
    ab_d = _banded_upper((D.T @ D).tocsr(), _DEG)
    target = 0.9 * tol  # margin: the arc-length resampling adds a tiny error
    if np.max(np.abs(q_all - qu[rep])) >= target:  # merged rows must fit the tolerance
        return None
    w0 = np.ones(m)
    w0[0] = w0[-1] = _ENDPOINT_WEIGHT

    def normal_eq(w: np.ndarray) -> np.ndarray:
        ab = np.zeros((_DEG + 1, nb))
        for a in range(_DEG + 1):
            for b in range(a, _DEG + 1):
                ab[_DEG - (b - a), :] += np.bincount(j0 + b, w * vals[:, a] * vals[:, b],
                                                     minlength=nb)
        return ab

    ref = float(np.mean(normal_eq(np.ones(m))[_DEG, 1:-1]))
    scale = ref / float(np.mean(ab_d[_DEG]))
    Bt = B.T.tocsr()
    for lam in (1e6, 1e4, 1e2, 1.0):
        w = w0.copy()
        for _ in range(25):
            ab = normal_eq(w)
            ab += lam * scale * ab_d
            try:
                c = solveh_banded(ab, Bt @ (w[:, None] * qu), lower=False, check_finite=False)
            except np.linalg.LinAlgError:
                break
            fit = B @ c
            # every input row (merged ones at their representative's parameter)
            ratio_rows = np.max(np.abs(fit[rep] - q_all), axis=1) / target
            ratio = np.zeros(m)
            np.maximum.at(ratio, rep, ratio_rows)
            over = ratio > 1.0
            if not over.any():
                return BSpline(t, c, _DEG), lam
            w[over] *= np.minimum(ratio[over] ** 2 * 4.0, 1e4)
    return None


def fit_within_task_space(q: np.ndarray, tolerance: float,
                          tcp_batch: Callable[[np.ndarray], np.ndarray],
                          position_tol: float, angle_tol: float,
                          fit: Callable[[np.ndarray, float], FittedPath] | None = None
                          ) -> tuple[FittedPath, dict[str, float]]:
    """:func:`fit_joint_path`, with the joint-space ``tolerance`` tightened until the TCP of
    the fit at every waypoint stays within ``position_tol`` (m) and ``angle_tol`` (rad) of
    the TCP of the waypoint (``tcp_batch(Q) -> (n, 4, 4)``). A joint tolerance of 1e-3 rad
    moves an iiwa's pen by ~0.5 mm: the bound has to be in task space. Falls back to exact
    interpolation (tolerance 0). Returns the fit and the TCP figures of the accepted one."""
    fit = fit or fit_joint_path
    H_way = tcp_batch(q)
    tol = float(tolerance)
    for _ in range(6):
        fp = fit(q, tol)
        if fp.method != "smoothing":  # interpolating: the waypoints are reproduced exactly
            return fp, {"fit_tcp_position_m": 0.0, "fit_tcp_angle_rad": 0.0,
                        "tolerance_rad": tol}
        H_fit = tcp_batch(fp.path(fp.s_waypoints))
        dp = float(np.max(np.linalg.norm(H_fit[:, :3, 3] - H_way[:, :3, 3], axis=1)))
        c = np.einsum("nij,nij->n", H_fit[:, :3, :3], H_way[:, :3, :3])
        da = float(np.max(np.arccos(np.clip((c - 1.0) / 2.0, -1.0, 1.0))))
        ratio = max(dp / position_tol, da / angle_tol)
        if ratio <= 1.0:
            return fp, {"fit_tcp_position_m": dp, "fit_tcp_angle_rad": da,
                        "tolerance_rad": tol}
        tol *= max(0.05, 0.8 / ratio)
    fp = fit(q, 0.0)
    return fp, {"fit_tcp_position_m": 0.0, "fit_tcp_angle_rad": 0.0, "tolerance_rad": 0.0}
