"""Analytic forward and inverse kinematics of the KUKA LBR iiwa 14 R820 (7 DoF, S-R-S arm).

Derived from the geometry alone (thesis Appendix A.1, Tab. A.1); no third-party IK code.

Joint convention (KUKA A1..A7 in radians, identical to Drake's ``iiwa14`` URDF): at q = 0 the
arm stands straight up and every link frame is aligned with the base frame B. In that pose
the joint axes, expressed in B, are

    A1: +z   A2: +y   A3: +z   A4: -y   A5: +z   A6: +y   A7: +z

so that

    H_B_E(q) = Rz(q1) Tz(d_bs) Ry(q2) Rz(q3) Tz(d_se) Ry(-q4) Rz(q5) Tz(d_ew) Ry(q6) Rz(q7) Tz(d_wf)

with shoulder S = (0, 0, d_bs) (A2/A1/A3 intersect), elbow at A4, wrist W at A6 (A5/A6/A7
intersect). The returned frame E is KUKA's flange frame: origin on the flange face, z along
the flange normal (pointing away from the robot), x/y as Drake's ``iiwa_link_7`` — i.e.
Drake's ``iiwa_link_7`` frame translated by ``d_wf - 0.081`` along its z (for d_wf = 0.126 it
is exactly Drake's ``iiwa_link_ee_kuka`` frame; verified to 1e-15 with pinocchio).
Lengths: d_bs = 0.1575 + 0.2025, d_se = 0.2045 + 0.2155, d_ew = 0.1845 + 0.2155,
d_wf = 0.081 + 0.045 = 0.126 (standard flange) or 0.081 + 0.071 = 0.152 (media flange,
thesis Tab. A.1 rows 7-8).

Arm angle psi (the redundancy). The elbow of every solution lies on a circle about the
S->W axis u. psi is the right-handed rotation angle of the elbow on that circle about u,
measured from the reference half-plane psi = 0: the vertical plane through S and W (the
arm plane of the configurations with q3 = 0 or q3 = pi, the usual q3 = 0 reference) on the
+z_B side of the line S-W (elbow up). psi = pi is the same plane with the elbow below.
psi describes the physical elbow position, so it is the same for all 8 branches: for a
given pose and psi the shoulder, elbow and wrist points are fixed and the branches are the
2^3 sign choices

    bit 0 (1): shoulder  (q1, q2, q3) -> (q1 + pi, -q2, q3 + pi)         q2 < 0
    bit 1 (2): elbow     (q3, q4, q5) -> (q3 + pi, -q4, q5 + pi)         q4 < 0
    bit 2 (4): wrist     (q5, q6, q7) -> (q5 + pi, -q6, q7 + pi)         q6 < 0

(branch = bit0 + 2 bit1 + 4 bit2, base branch 0 has q2, q4, q6 >= 0). Joint ranges are all
below 360 deg, so each joint has one representative in (-pi, pi] and no 2 pi turn variants.

Degenerate cases (documented conventions, never NaN):
- W on the A1 axis (u = +-z_B): the vertical reference plane is undefined; x_B is used in
  place of z_B to define psi = 0.
- Stretched arm (q4 = 0): the elbow circle has radius 0; psi then fixes the rotation of the
  arm plane (normal = A4 axis) about u, continuous with the bent case.
- Shoulder singular (q2 = 0) / wrist singular (q6 = 0): only q1 + q3 (q5 + q7) is defined;
  we return q1 = 0 (q5 = 0) for that branch pair, so other splits of the sum are not
  enumerated (a measure-zero set of poses).

Accuracy: FK(IK(H)) reproduces H to ~1e-15. Joint values are accurate to ~1e-12 rad away
from singularities; near the stretched arm the pose fixes q4 only to ~sqrt(eps) ~ 1e-8 rad
(cosine law), so a solution that is both nearly stretched and exactly on a joint limit may
fall 1e-9 outside the limit and be dropped. Joint values within 1e-10 rad outside a limit
are accepted and clipped onto it.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cellsvc.errors import InvalidInput
from cellsvc.kinematics.filters import min_distance_indices
from cellsvc.transforms import check_transform, check_transforms

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "D_BS",
    "D_EW",
    "D_SE",
    "D_WF_MEDIA",
    "D_WF_STANDARD",
    "IIWA14_Q_MAX",
    "IIWA14_Q_MIN",
    "IIWA14_V_MAX",
    "IiwaIKResult",
    "iiwa_arm_angle",
    "iiwa_fk",
    "iiwa_ik",
    "iiwa_psi_grid",
    "min_distance_filter",
]

# Link lengths (m), thesis Tab. A.1 / KUKA data sheet / Drake iiwa14 URDF.
D_BS = 0.360  # base -> shoulder (A2)
D_SE = 0.420  # shoulder -> elbow (A4)
D_EW = 0.400  # elbow -> wrist (A6)
D_WF_STANDARD = 0.126  # wrist -> standard flange (KUKA, Drake)
D_WF_MEDIA = 0.152  # wrist -> media flange (thesis Tab. A.1 rows 7-8: 81 + 71 mm)

# Tab. A.1 joint limits and maximum joint velocities.
IIWA14_Q_MAX = np.deg2rad([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0])
IIWA14_Q_MIN = -IIWA14_Q_MAX
IIWA14_V_MAX = np.deg2rad([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0])
for _a in (IIWA14_Q_MAX, IIWA14_Q_MIN, IIWA14_V_MAX):
    _a.setflags(write=False)  # shared module constants: copy before changing

# Poses whose wrist lies up to this much (in cos q4) beyond full stretch are treated as
# stretched (position error < 1e-10 m): FK of a stretched q rounds either way.
_C4_TOL = 1e-10
_C4_SNAP = 2e-15
# Joint values within this of a limit are accepted and clipped onto it (rounding of values
# that sit exactly on a limit).
_LIMIT_TOL = 1e-10
# Below this |z_B x u| the vertical reference plane is undefined (W on the A1 axis).
_AXIS_TOL = 1e-9
# Work-array size (poses x psis) per chunk of iiwa_ik.
_CHUNK_ELEMS = 8192

# Branch sign pattern: rows = branch 0..7, bit0 shoulder, bit1 elbow, bit2 wrist.
_BITS = np.array([[(b >> k) & 1 for k in range(3)] for b in range(8)], dtype=float)
# For each branch and joint: 0 = base value, 1 = flipped value. Shoulder flip touches
# q1, q2, q3; elbow flip q3, q4, q5; wrist flip q5, q6, q7; two flips on one joint cancel.
_B_SELECT = np.stack(
    [_BITS[:, 0], _BITS[:, 0], (_BITS[:, 0] + _BITS[:, 1]) % 2, _BITS[:, 1],
     (_BITS[:, 1] + _BITS[:, 2]) % 2, _BITS[:, 2], _BITS[:, 2]], axis=1).astype(np.intp)
_B_COLS = _B_SELECT * 7 + np.arange(7)  # (8, 7) column into [base q1..q7, flipped q1..q7]


@dataclass(frozen=True)
class IiwaIKResult:
    """All IK solutions of one pose: ``q`` (k, 7) rad, ``psi`` (k,) rad, ``branch`` (k,).

    Rows are ordered by psi (in the order given) and then by branch number.
    """

    q: FloatArray
    psi: FloatArray
    branch: IntArray

    def __len__(self) -> int:
        return int(self.q.shape[0])


# --------------------------------------------------------------------------- helpers


def _check_lengths(d_bs: float, d_se: float, d_ew: float, d_wf: float) -> None:
    for name, v in (("d_bs", d_bs), ("d_se", d_se), ("d_ew", d_ew), ("d_wf", d_wf)):
        if not (np.isfinite(v) and v > 0):
            raise InvalidInput(f"{name} must be a positive finite length, got {v!r}", field=name)


def _check_q(q: ArrayLike, field: str = "q") -> tuple[FloatArray, bool]:
    try:
        Q = np.asarray(q, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{field}: not numeric", field=field) from exc
    single = Q.ndim == 1
    Q = np.atleast_2d(Q)
    if Q.ndim != 2 or Q.shape[1] != 7:
        raise InvalidInput(f"{field}: expected shape (7,) or (N, 7), got {np.shape(q)}",
                           field=field)
    if not np.all(np.isfinite(Q)):
        raise InvalidInput(f"{field}: contains NaN or infinity", field=field)
    return Q, single


def _wrap(x: FloatArray) -> FloatArray:
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - x, 2.0 * np.pi)


def _reference_frame(u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit vectors a (psi = 0 direction) and b = u x a, both orthogonal to u; u (..., 3)."""
    ez = np.array([0.0, 0.0, 1.0])
    a = ez - u[..., 2:3] * u
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    on_axis = n[..., 0] < _AXIS_TOL
    if np.any(on_axis):
        ex = np.array([1.0, 0.0, 0.0])
        a_alt = ex - u[..., 0:1] * u
        a = np.where(on_axis[..., None], a_alt, a)
        n = np.linalg.norm(a, axis=-1, keepdims=True)
    a = a / n
    # One Gram-Schmidt pass more: for u close to z_B, a is the quotient of two tiny numbers
    # and its orthogonality to u would degrade to ~1e-16 / n.
    a = a - np.sum(a * u, axis=-1, keepdims=True) * u
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = np.cross(u, a)
    return a, b


def _rot_z_y(Q: FloatArray) -> FloatArray:
    """Per-joint rotation matrices; returns (N, 7, 3, 3) with the A4 axis as -y."""
    c, s = np.cos(Q), np.sin(Q)
    N = Q.shape[0]
    R = np.zeros((N, 7, 3, 3))
    for j in (0, 2, 4, 6):  # about z
        R[:, j, 0, 0] = c[:, j]
        R[:, j, 0, 1] = -s[:, j]
        R[:, j, 1, 0] = s[:, j]
        R[:, j, 1, 1] = c[:, j]
        R[:, j, 2, 2] = 1.0
    for j, sg in ((1, 1.0), (3, -1.0), (5, 1.0)):  # about +y (A2, A6) or -y (A4)
        R[:, j, 0, 0] = c[:, j]
        R[:, j, 0, 2] = sg * s[:, j]
        R[:, j, 1, 1] = 1.0
        R[:, j, 2, 0] = -sg * s[:, j]
        R[:, j, 2, 2] = c[:, j]
    return R


def _chain(Q: FloatArray, d_bs: float, d_se: float, d_ew: float, d_wf: float
           ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Elbow point, R03 (after A3), wrist point W, flange rotation and position; (N, ...)."""
    Rj = _rot_z_y(Q)
    S = np.array([0.0, 0.0, d_bs])
    R = Rj[:, 0] @ Rj[:, 1] @ Rj[:, 2]
    R03 = R
    elbow = S + d_se * R[:, :, 2]
    R = R @ Rj[:, 3] @ Rj[:, 4]
    W = elbow + d_ew * R[:, :, 2]
    R = R @ Rj[:, 5] @ Rj[:, 6]
    p = W + d_wf * R[:, :, 2]
    return elbow, R03, W, R, p


# --------------------------------------------------------------------------- public API


def iiwa_fk(q: ArrayLike, *, d_bs: float = D_BS, d_se: float = D_SE, d_ew: float = D_EW,
            d_wf: float = D_WF_STANDARD) -> FloatArray:
    """Flange pose H_B_E of the LBR iiwa 14 R820 for q (7,) -> (4, 4) or (N, 7) -> (N, 4, 4).

    KUKA joint convention and flange frame, see the module docstring; metres.
    """
    _check_lengths(d_bs, d_se, d_ew, d_wf)
    Q, single = _check_q(q)
    _, _, _, R, p = _chain(Q, d_bs, d_se, d_ew, d_wf)
    H = np.zeros((Q.shape[0], 4, 4))
    H[:, :3, :3] = R
    H[:, :3, 3] = p
    H[:, 3, 3] = 1.0
    return H[0] if single else H


def iiwa_arm_angle(q: ArrayLike, *, d_bs: float = D_BS, d_se: float = D_SE, d_ew: float = D_EW,
                   d_wf: float = D_WF_STANDARD) -> FloatArray | float:
    """Arm angle psi(q) in (-pi, pi] (the psi for which :func:`iiwa_ik` returns q).

    (7,) -> float, (N, 7) -> (N,). The A4 axis y3 is normal to the arm plane; the elbow
    direction from the S-W axis is e = sign(q4) (y3 x u) (q4 = 0 counts as +), which also
    covers the stretched arm.
    """
    _check_lengths(d_bs, d_se, d_ew, d_wf)
    Q, single = _check_q(q)
    _, R03, W, _, _ = _chain(Q, d_bs, d_se, d_ew, d_wf)
    SW = W - np.array([0.0, 0.0, d_bs])
    u = SW / np.maximum(np.linalg.norm(SW, axis=-1, keepdims=True), 1e-300)
    a, b = _reference_frame(u)
    sgn = np.where(Q[:, 3] < 0, -1.0, 1.0)[:, None]
    e = sgn * np.cross(R03[:, :, 1], u)
    psi = np.arctan2(np.sum(e * b, axis=-1), np.sum(e * a, axis=-1))
    psi = _wrap(psi)
    return float(psi[0]) if single else psi


def iiwa_psi_grid(step: float = np.deg2rad(5.0)) -> FloatArray:
    """Uniform arm-angle grid over [-pi, pi): n = ceil(2 pi / step) values, spacing 2 pi / n.

    For a step that divides 2 pi (e.g. 5 deg -> 72 values) the spacing is exactly ``step``.
    """
    if not (np.isfinite(step) and step > 0):
        raise InvalidInput(f"psi_step must be positive and finite, got {step!r}",
                           field="psi_step")
    n = int(np.ceil(2.0 * np.pi / step - 1e-9))
    if n > 100_000:
        raise InvalidInput(f"psi_step {step!r} gives {n} grid values (max 100000)",
                           field="psi_step")
    return -np.pi + (2.0 * np.pi / n) * np.arange(n)


def iiwa_ik(H_B_E: ArrayLike, psis: ArrayLike, *, d_bs: float = D_BS, d_se: float = D_SE,
            d_ew: float = D_EW, d_wf: float = D_WF_STANDARD,
            q_min: ArrayLike = IIWA14_Q_MIN, q_max: ArrayLike = IIWA14_Q_MAX,
            ) -> list[IiwaIKResult]:
    """All IK solutions within [q_min, q_max] for each pose and each arm angle in ``psis``.

    H_B_E: (4, 4) or (N, 4, 4) flange poses in the base frame (KUKA flange frame, metres).
    psis: (m,) arm angles (rad), see the module docstring; e.g. :func:`iiwa_psi_grid`.
    Returns one :class:`IiwaIKResult` per pose (a list of length 1 for a single pose); up to
    8 m solutions each, empty arrays for unreachable poses. Vectorised over poses x psis x
    branches.
    """
    Hs, psi, lo, hi = _validated(H_B_E, psis, d_bs, d_se, d_ew, d_wf, q_min, q_max)
    out: list[IiwaIKResult] = []
    # Chunks keep the (poses x psis) work arrays cache-sized.
    step = max(1, _CHUNK_ELEMS // max(1, psi.shape[0]))
    for i in range(0, Hs.shape[0], step):
        out.extend(_ik_chunk(Hs[i:i + step], psi, d_bs, d_se, d_ew, d_wf, lo, hi))
    return out


def iiwa_ik_flat(H_B_E: ArrayLike, psis: ArrayLike, *, d_bs: float = D_BS, d_se: float = D_SE,
                 d_ew: float = D_EW, d_wf: float = D_WF_STANDARD,
                 q_min: ArrayLike = IIWA14_Q_MIN, q_max: ArrayLike = IIWA14_Q_MAX,
                 ) -> tuple[FloatArray, np.ndarray]:
    """:func:`iiwa_ik` as one (sum k_i, 7) array (pose-major, same rows and order) and the
    counts k_i per pose: no result object per pose (ladder graphs solve 10^5 poses)."""
    Hs, psi, lo, hi = _validated(H_B_E, psis, d_bs, d_se, d_ew, d_wf, q_min, q_max)
    qs: list[FloatArray] = []
    counts: list[np.ndarray] = []
    step = max(1, _CHUNK_ELEMS // max(1, psi.shape[0]))
    for i in range(0, Hs.shape[0], step):
        Q, _, _, c = _ik_chunk_flat(Hs[i:i + step], psi, d_bs, d_se, d_ew, d_wf, lo, hi)
        qs.append(Q)
        counts.append(c)
    if not qs:
        return np.zeros((0, 7)), np.zeros(0, dtype=np.intp)
    return np.concatenate(qs), np.concatenate(counts)


def _validated(H_B_E: ArrayLike, psis: ArrayLike, d_bs: float, d_se: float, d_ew: float,
               d_wf: float, q_min: ArrayLike, q_max: ArrayLike
               ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The checked inputs of :func:`iiwa_ik`: poses (N, 4, 4), psis, q_min, q_max."""
    _check_lengths(d_bs, d_se, d_ew, d_wf)
    try:
        H = np.asarray(H_B_E, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput("H_B_E: not a numeric (4, 4) or (N, 4, 4) array",
                           field="H_B_E") from exc
    if H.ndim == 2:
        Hs = check_transform(H, field="H_B_E")[None]
    else:
        Hs = check_transforms(H, field="H_B_E")
    try:
        psi = np.atleast_1d(np.asarray(psis, dtype=float))
    except (TypeError, ValueError) as exc:
        raise InvalidInput("psis: not numeric", field="psis") from exc
    if psi.ndim != 1 or not np.all(np.isfinite(psi)):
        raise InvalidInput("psis: expected a 1-D array of finite angles", field="psis")
    lo = np.asarray(q_min, dtype=float)
    hi = np.asarray(q_max, dtype=float)
    if lo.shape != (7,) or hi.shape != (7,) or not np.all(np.isfinite(lo) & np.isfinite(hi)):
        raise InvalidInput("q_min/q_max: expected 7 finite values each", field="q_min")
    if np.any(lo > hi):
        raise InvalidInput("q_min must not exceed q_max", field="q_min")
    return Hs, psi, lo, hi


def _ik_chunk(Hs: FloatArray, psi: FloatArray, d_bs: float, d_se: float, d_ew: float,
              d_wf: float, lo: FloatArray, hi: FloatArray) -> list[IiwaIKResult]:
    """:func:`_ik_chunk_flat` as one result per pose."""
    Qs, psi_s, br_s, counts = _ik_chunk_flat(Hs, psi, d_bs, d_se, d_ew, d_wf, lo, hi)
    offs = np.concatenate([[0], np.cumsum(counts)]).tolist()
    return [IiwaIKResult(q=Qs[o0:o1], psi=psi_s[o0:o1], branch=br_s[o0:o1])
            for o0, o1 in pairwise(offs)]


def _ik_chunk_flat(Hs: FloatArray, psi: FloatArray, d_bs: float, d_se: float, d_ew: float,
                   d_wf: float, lo: FloatArray, hi: FloatArray
                   ) -> tuple[FloatArray, FloatArray, np.ndarray, np.ndarray]:
    """Core of :func:`iiwa_ik` on validated input: solutions (pose-major), their psi and
    branch, counts per pose. Vectors are kept as separate x/y/z
    component arrays of shape (N, m) (or (N, 1) before the psi broadcast): contiguous,
    no small-axis reductions."""
    N, m = Hs.shape[0], psi.shape[0]
    xE = [Hs[:, k, 0:1] for k in range(3)]  # flange x axis, (N, 1) each
    zE = [Hs[:, k, 2:3] for k in range(3)]  # flange z axis
    SW = [Hs[:, k, 3:4] - d_wf * zE[k] for k in range(3)]
    SW[2] = SW[2] - d_bs
    L = np.sqrt(SW[0] * SW[0] + SW[1] * SW[1] + SW[2] * SW[2])  # (N, 1)
    Ls = np.maximum(L, 1e-300)
    u = [c / Ls for c in SW]

    # Elbow angle from the cosine law (q4 >= 0 in the base branch).
    c4 = (L * L - d_se * d_se - d_ew * d_ew) / (2.0 * d_se * d_ew)
    reach = ((c4 <= 1.0 + _C4_TOL) & (c4 >= -1.0 - _C4_TOL) & (L > 0))[:, 0]
    # Snap rounding-level bends to the exactly stretched arm: sqrt(1 - c4^2) would turn a
    # few ulps of c4 into q4 ~ 3e-8 (position change of the snap < 1e-15 m).
    c4 = np.where(c4 > 1.0 - _C4_SNAP, 1.0, np.maximum(c4, -1.0))
    s4 = np.sqrt(1.0 - c4 * c4)
    q4 = np.broadcast_to(np.arctan2(s4, c4), (N, m))
    # Angle beta at S between S->E and S->W (law of cosines / sines), normalised.
    cb = d_se + d_ew * c4
    sb = d_ew * s4
    nb = np.maximum(np.hypot(cb, sb), 1e-300)
    cb, sb = cb / nb, sb / nb

    a3, b3 = _reference_frame(np.concatenate(u, axis=1))  # (N, 3)
    a = [a3[:, k:k + 1] for k in range(3)]
    b = [b3[:, k:k + 1] for k in range(3)]
    cp, sp = np.cos(psi)[None, :], np.sin(psi)[None, :]  # (1, m)

    def lin(A: FloatArray, B: FloatArray, C: FloatArray | float = 0.0) -> FloatArray:
        """cos(psi) A + sin(psi) B + C for per-pose coefficients (N, 1) -> (N, m)."""
        return cp * A + sp * B + C

    # Elbow direction off the S-W axis e = cos(psi) a + sin(psi) b; A4 axis (normal to the
    # arm plane) y3 = u x e = cos(psi) b - sin(psi) a; upper-arm direction
    # z3 = cb u + sb e; x3 = cb e - sb u (in the arm plane, towards the elbow). Every
    # quantity below is linear in (cos psi, sin psi) with per-pose coefficients.
    z3 = [lin(sb * a[k], sb * b[k], cb * u[k]) for k in range(3)]
    x3 = [lin(cb * a[k], cb * b[k], -sb * u[k]) for k in range(3)]
    # Shoulder: R03 = [x3 y3 z3] = Rz(q1) Ry(q2) Rz(q3) with q2 >= 0.
    h2 = np.hypot(z3[0], z3[1])
    q1 = np.arctan2(z3[1], z3[0])
    q2 = np.arctan2(h2, z3[2])
    deg = h2 < 1e-150  # q2 = 0 (to subnormal precision): q1 := 0, q3 takes the sum
    hs = np.where(deg, 1.0, h2)
    c1, s1 = np.where(deg, 1.0, z3[0] / hs), np.where(deg, 0.0, z3[1] / hs)
    q1 = np.where(deg, 0.0, q1)
    c2, s2 = z3[2], h2
    # Rz(q3) = Ry(-q2) Rz(-q1) R03, robust also for q2 ~ 0.
    t = c1 * x3[0] + s1 * x3[1]
    q3 = np.arctan2(c1 * x3[1] - s1 * x3[0], c2 * t - s2 * x3[2])

    # Wrist: R4 = R03 Ry(-q4) = [x4 y3 z4] with x4 = c4 x3 + s4 z3, z4 = c4 z3 - s4 x3,
    # i.e. x4 = k1 e + k2 u, z4 = k1 u - k2 e (k1 = cos(beta - q4), k2 = sin(q4 - beta)).
    # R47 = R4^T R_E = Rz(q5) Ry(q6) Rz(q7) with q6 >= 0; its entries are dot products
    # of x4, y3, z4 with the flange axes, again linear in (cos psi, sin psi).
    k1 = c4 * cb + s4 * sb
    k2 = s4 * cb - c4 * sb

    def dots(v: list[FloatArray]) -> tuple[FloatArray, FloatArray, FloatArray]:
        return (sum(a[k] * v[k] for k in range(3)), sum(b[k] * v[k] for k in range(3)),
                sum(u[k] * v[k] for k in range(3)))

    az, bz, uz = dots(zE)
    ax, bx, ux = dots(xE)
    r02 = lin(k1 * az, k1 * bz, k2 * uz)
    r12 = lin(bz, -az)
    r22 = lin(-k2 * az, -k2 * bz, k1 * uz)
    r00 = lin(k1 * ax, k1 * bx, k2 * ux)
    r10 = lin(bx, -ax)
    r20 = lin(-k2 * ax, -k2 * bx, k1 * ux)
    h6 = np.hypot(r02, r12)
    q5 = np.arctan2(r12, r02)
    q6 = np.arctan2(h6, r22)
    deg = h6 < 1e-150  # q6 = 0: q5 := 0, q7 takes the sum
    hs = np.where(deg, 1.0, h6)
    c5, s5 = np.where(deg, 1.0, r02 / hs), np.where(deg, 0.0, r12 / hs)
    q5 = np.where(deg, 0.0, q5)
    t = c5 * r00 + s5 * r10
    q7 = np.arctan2(c5 * r10 - s5 * r00, r22 * t - h6 * r20)

    # Each joint takes only two values over the 8 branches (module docstring): the base
    # value and its flip (q + pi wrapped to (-pi, pi], or -q). Check limits per joint and
    # value, then combine the masks of the 8 branches.
    base = (q1, q2, q3, q4, q5, q6, q7)
    flip = tuple(-v if j in (1, 3, 5) else np.where(v > 0.0, v - np.pi, v + np.pi)
                 for j, v in enumerate(base))
    vals = (base, flip)
    inlim = [[(vals[s][j] >= lo[j] - _LIMIT_TOL) & (vals[s][j] <= hi[j] + _LIMIT_TOL)
              for j in range(7)] for s in range(2)]
    # Values within _LIMIT_TOL outside a limit are accepted: put them onto the limit.
    vals = tuple(tuple(np.clip(v, lo[j], hi[j]) for j, v in enumerate(vs)) for vs in vals)
    ok = np.empty((N, m, 8), dtype=bool)
    for br in range(8):
        sel = _B_SELECT[br]
        mk = inlim[sel[0]][0] & reach[:, None]
        for j in range(1, 7):
            mk &= inlim[sel[j]][j]
        ok[:, :, br] = mk

    # All 8 branch rows at once: columns of [base q1..q7, flipped q1..q7] picked by _B_COLS.
    Wv = np.stack(vals[0] + vals[1], axis=-1).reshape(N * m, 14)
    okf = ok.reshape(N, m * 8)
    Qs = np.take(Wv, _B_COLS, axis=1).reshape(N, m * 8, 7)[okf]  # ordered pose, psi, branch
    flat = np.flatnonzero(okf) % (m * 8)
    psi_s = psi[flat // 8]
    br_s = (flat % 8).astype(np.int64)
    return Qs, psi_s, br_s, okf.sum(axis=1)


def min_distance_filter(solutions: ArrayLike, q_ref: ArrayLike | None = None,
                        q_dist: float = 0.5) -> NDArray[np.intp]:
    """Minimum-distance filter (3.64) as row indices (use them to index q, psi and branch
    alike): :func:`cellsvc.kinematics.filters.min_distance_indices`."""
    return min_distance_indices(solutions, q_dist, q_ref)
