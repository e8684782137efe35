"""`RobotModel`: one robot as a pinocchio model plus limits, controller mapping and IK.

FK, frame Jacobians (2.13) and their time derivative come from pinocchio. Joint values
``q`` are MODEL joint values in radians; for the built-ins they equal the controller axis
values A1..An (same signs, same zero), so ``to_controller`` is only a unit conversion.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from cellsvc.errors import InvalidInput
from cellsvc.kinematics.filters import dedupe, min_distance_filter
from cellsvc.transforms import check_transform, check_transforms

__all__ = ["Capsule", "FloatArray", "RobotModel", "dedupe", "min_distance_filter"]

FloatArray = NDArray[np.float64]

IKBatchFn = Callable[[FloatArray, float | None], list[FloatArray]]
# Builds an IKBatchFn for given joint limits (q_min, q_max): used by ``with_limits``.
IKFactory = Callable[[FloatArray, FloatArray], IKBatchFn]
SingularityFn = Callable[[FloatArray, float], dict[str, bool]]


@dataclass(frozen=True)
class Capsule:
    """Segment p0-p1 swept by a sphere of ``radius``, in the frame ``joint_frames(q)[link]``."""

    link: int
    p0: FloatArray
    p1: FloatArray
    radius: float


class PerThreadData:
    """pinocchio's Model/Data split: ``model`` is shared, the ``data`` work buffer is per
    thread (created on first use) and per process (never pickled). Subclasses set
    ``self._tls = threading.local()`` when they are built."""

    model: pin.Model
    _tls: threading.local

    @property
    def data(self) -> pin.Data:
        """This thread's pinocchio work buffer for :attr:`model` (created on first use)."""
        d = getattr(self._tls, "data", None)
        if d is None:
            d = self._tls.data = self.model.createData()
        return d

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state.pop("_tls", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._tls = threading.local()


@dataclass(eq=False)
class RobotModel(PerThreadData):
    """A robot: pinocchio model, limits (SI), controller mapping, IK.

    Build one with :func:`cellsvc.kinematics.robot_model`.
    """

    name: str
    model: pin.Model
    flange_frame_id: int
    q_min: FloatArray
    q_max: FloatArray
    v_max: FloatArray
    a_max: FloatArray
    j_max: FloatArray
    # axis_value (rad) = controller_sign * q + controller_offset
    controller_sign: FloatArray
    controller_offset: FloatArray
    redundancy: int = 0
    capsules: list[Capsule] = field(default_factory=list)
    ik_solver: IKBatchFn | None = None
    ik_kind: str = "numeric"  # "spherical_wrist" | "iiwa_arm_angle" | "numeric"
    singularity_fn: SingularityFn | None = None
    default_psi_step: float = np.deg2rad(5.0)
    # Joint indices (0-based) whose value is a prismatic length (m) and not an angle.
    prismatic: tuple[int, ...] = ()
    info: dict[str, Any] = field(default_factory=dict)
    # Dynamics: True when the model's link inertias are real (a source is named in
    # info["inertia_source"]), False for kinematic placeholders. tau_max: the robot's
    # published joint torque limits (N m), None when unknown.
    has_dynamics: bool = False
    tau_max: FloatArray | None = None

    def __post_init__(self) -> None:
        # Built-ins are cached and shared: make the limit arrays read-only so that an
        # in-place edit raises instead of silently changing every user's robot.
        for name in ("q_min", "q_max", "v_max", "a_max", "j_max", "controller_sign",
                     "controller_offset"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            setattr(self, name, arr)
        if self.tau_max is not None:
            tau = np.array(self.tau_max, dtype=float)
            tau.setflags(write=False)
            self.tau_max = tau
        # pinocchio's Model/Data split: the model is shared (built-ins through the factory's
        # cache), the Data work buffer is per thread (see :attr:`data`).
        self._tls = threading.local()
        self._link_joint_ids = list(range(1, self.model.njoints))

    def __repr__(self) -> str:
        return (f"RobotModel(name={self.name!r}, dof={self.dof}, ik={self.ik_kind!r}, "
                f"redundancy={self.redundancy})")

    # ------------------------------------------------------------------ basics
    @property
    def dof(self) -> int:
        return int(self.model.nq)

    @property
    def has_analytic_ik(self) -> bool:
        return self.ik_kind != "numeric"

    @property
    def collision_capsules(self) -> list[Capsule]:
        return list(self.capsules)

    def with_limits(self, **overrides: ArrayLike | None) -> RobotModel:
        """A copy with some of q_min, q_max, v_max, a_max, j_max replaced (SI)."""
        kw: dict[str, FloatArray] = {}
        for name, val in overrides.items():
            if val is None:
                continue
            if name not in ("q_min", "q_max", "v_max", "a_max", "j_max"):
                raise InvalidInput(f"unknown limit {name!r}", field=name)
            arr = np.asarray(val, dtype=float)
            if arr.shape != (self.dof,) or not np.all(np.isfinite(arr)):
                raise InvalidInput(
                    f"{name}: expected {self.dof} finite numbers, got shape {arr.shape}",
                    field=name,
                )
            if name in ("v_max", "a_max", "j_max") and not np.all(arr > 0):
                raise InvalidInput(f"{name} must be positive", field=name)
            kw[name] = arr
        new = replace(self, **kw)
        if not np.all(new.q_min < new.q_max):
            raise InvalidInput("q_min must be below q_max for every joint", field="q_min")
        if "q_min" in kw or "q_max" in kw:
            new.ik_solver = None if self.ik_solver is None else self._rebind_ik(new)
        return new

    def _rebind_ik(self, new: RobotModel) -> IKBatchFn | None:
        factory = self.info.get("ik_factory")
        if factory is None:
            # Same solver, stricter limits: filter its output.
            base = self.ik_solver
            assert base is not None

            def filtered(H: FloatArray, psi_step: float | None) -> list[FloatArray]:
                return [s[np.all((s >= new.q_min - 1e-12) & (s <= new.q_max + 1e-12), axis=1)]
                        for s in base(H, psi_step)]

            return filtered
        return factory(new.q_min, new.q_max)

    # ------------------------------------------------------------------ validation
    def _q(self, q: ArrayLike, field: str = "q") -> FloatArray:
        try:
            a = np.asarray(q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"{field}: not numeric", field=field) from exc
        if a.shape != (self.dof,):
            raise InvalidInput(f"{field}: expected shape ({self.dof},), got {a.shape}",
                               field=field)
        if not np.all(np.isfinite(a)):
            raise InvalidInput(f"{field}: contains NaN or infinity", field=field)
        return a

    def _Q(self, Q: ArrayLike, field: str = "Q") -> FloatArray:
        a = np.asarray(Q, dtype=float)
        if a.ndim != 2 or a.shape[1] != self.dof:
            raise InvalidInput(f"{field}: expected shape (N, {self.dof}), got {a.shape}",
                               field=field)
        if not np.all(np.isfinite(a)):
            raise InvalidInput(f"{field}: contains NaN or infinity", field=field)
        return a

    def within_limits(self, Q: ArrayLike, tol: float = 1e-9) -> NDArray[np.bool_]:
        Q = np.asarray(Q, dtype=float)
        return np.all((Q >= self.q_min - tol) & (Q <= self.q_max + tol), axis=-1)

    # ------------------------------------------------------------------ FK / Jacobians
    def fk(self, q: ArrayLike) -> FloatArray:
        """H_B_E: controller flange frame in the robot base frame (m)."""
        qq = self._q(q)
        data = self.data
        pin.framesForwardKinematics(self.model, data, qq)
        return data.oMf[self.flange_frame_id].homogeneous.copy()

    def fk_batch(self, Q: ArrayLike) -> FloatArray:
        Q = self._Q(Q)
        out = np.empty((len(Q), 4, 4))
        fid = self.flange_frame_id
        model, data = self.model, self.data
        for i, q in enumerate(Q):
            pin.framesForwardKinematics(model, data, q)
            out[i] = data.oMf[fid].homogeneous
        return out

    def jacobian(self, q: ArrayLike) -> FloatArray:
        """Geometric Jacobian of the flange, rows [v; omega], in base axes (2.13)."""
        qq = self._q(q)
        return pin.computeFrameJacobian(
            self.model, self.data, qq, self.flange_frame_id, pin.LOCAL_WORLD_ALIGNED
        ).copy()

    def jacobian_dot(self, q: ArrayLike, qd: ArrayLike) -> FloatArray:
        """Time derivative of :meth:`jacobian` along joint velocity ``qd``."""
        qq = self._q(q)
        vv = self._q(qd, "qd")
        data = self.data
        pin.computeJointJacobiansTimeVariation(self.model, data, qq, vv)
        pin.updateFramePlacements(self.model, data)
        return pin.getFrameJacobianTimeVariation(
            self.model, data, self.flange_frame_id, pin.LOCAL_WORLD_ALIGNED
        ).copy()

    def joint_frames(self, q: ArrayLike) -> FloatArray:
        """Pose in the base frame of every moving link's frame, (dof, 4, 4)."""
        qq = self._q(q)
        data = self.data
        pin.forwardKinematics(self.model, data, qq)
        return np.stack([data.oMi[j].homogeneous for j in self._link_joint_ids])

    def joint_frames_batch(self, Q: ArrayLike) -> FloatArray:
        Q = self._Q(Q)
        out = np.empty((len(Q), len(self._link_joint_ids), 4, 4))
        model, data = self.model, self.data
        for i, q in enumerate(Q):
            pin.forwardKinematics(model, data, q)
            for k, j in enumerate(self._link_joint_ids):
                out[i, k] = data.oMi[j].homogeneous
        return out

    # ------------------------------------------------------------------ IK
    def ik(self, H: ArrayLike, psi_step: float | None = None,
           q_dist: float | None = None) -> FloatArray:
        """Every solution of fk(q) = H within joint limits, (k, dof); may be empty.

        6R spherical wrist: all branches and 2*pi turn variants. iiwa: all branches on the
        arm-angle grid ``psi_step`` (rad, default 5 deg). Numeric robots: what damped least
        squares from many seeds finds (incomplete). ``q_dist``: apply the minimum-distance
        filter (3.64) afterwards (max norm, rad).
        """
        HH = check_transform(H, field="H")
        return self._solve(HH[None], psi_step, q_dist)[0]

    def ik_batch(self, H: ArrayLike, psi_step: float | None = None,
                 q_dist: float | None = None) -> list[FloatArray]:
        """One (k_i, dof) array of solutions per pose of H (N, 4, 4); vectorised."""
        HH = _check_poses(H)
        return self._solve(HH, psi_step, q_dist)

    def ik_batch_flat(self, H: ArrayLike, psi_step: float | None = None,
                      q_dist: float | None = None, *, check: bool = True
                      ) -> tuple[FloatArray, np.ndarray]:
        """:meth:`ik_batch` as one (sum k_i, dof) array (pose-major, same rows and order)
        and the counts k_i; solvers with a ``flat`` method skip the per-pose arrays.
        ``check=False`` skips the pose validation (callers that built valid transforms)."""
        HH = _check_poses(H) if check else np.asarray(H, dtype=float)
        flat = getattr(self.ik_solver, "flat", None)
        if flat is not None and not q_dist:
            if psi_step is not None and not (np.isfinite(psi_step) and 0 < psi_step <= np.pi):
                raise InvalidInput("psi_step must be in (0, pi] rad", field="psi_step")
            Q, counts = flat(HH, psi_step)
            return np.asarray(Q, dtype=float).reshape(-1, self.dof), np.asarray(counts)
        sols = self._solve(HH, psi_step, q_dist)
        counts = np.fromiter((len(x) for x in sols), dtype=np.intp, count=len(sols))
        parts = [np.asarray(x, dtype=float).reshape(-1, self.dof) for x in sols if len(x)]
        return (np.concatenate(parts) if parts else np.zeros((0, self.dof))), counts

    def _solve(self, H: FloatArray, psi_step: float | None,
               q_dist: float | None = None) -> list[FloatArray]:
        if psi_step is not None and not (np.isfinite(psi_step) and 0 < psi_step <= np.pi):
            raise InvalidInput("psi_step must be in (0, pi] rad", field="psi_step")
        if q_dist is not None and not (np.isfinite(q_dist) and q_dist >= 0):
            raise InvalidInput("q_dist must be finite and >= 0", field="q_dist")
        if self.ik_solver is None:
            from cellsvc.kinematics.numeric_ik import numeric_ik_batch

            sols = numeric_ik_batch(self, H)
        else:
            sols = self.ik_solver(H, psi_step)
        if q_dist:
            sols = [min_distance_filter(s, q_dist) for s in sols]
        return sols

    # ------------------------------------------------------------------ controller mapping
    def to_controller(self, q: ArrayLike) -> FloatArray:
        """Model joint values (rad) -> controller axis values A1..An (deg; mm for prismatic)."""
        q = np.asarray(q, dtype=float)
        if q.shape[-1] != self.dof:
            raise InvalidInput(f"q: last dimension must be {self.dof}", field="q")
        a = self.controller_sign * q + self.controller_offset
        out = np.degrees(a)
        if self.prismatic:
            idx = list(self.prismatic)
            out[..., idx] = a[..., idx] * 1e3
        return out

    def from_controller(self, a_deg: ArrayLike) -> FloatArray:
        """Controller axis values (deg; mm for prismatic) -> model joint values (rad / m)."""
        a = np.asarray(a_deg, dtype=float)
        if a.shape[-1] != self.dof:
            raise InvalidInput(f"a: last dimension must be {self.dof}", field="a")
        r = np.radians(a)
        if self.prismatic:
            idx = list(self.prismatic)
            r[..., idx] = a[..., idx] * 1e-3
        return (r - self.controller_offset) * self.controller_sign

    # ------------------------------------------------------------------ reports
    def manipulability(self, q: ArrayLike) -> tuple[float, float]:
        """(sqrt(det(J J^T)), smallest singular value of J)."""
        s = np.linalg.svd(self.jacobian(q), compute_uv=False)
        return float(np.prod(s)), float(s[-1])

    def singularity(self, q: ArrayLike, tol: float = 1e-3) -> dict[str, Any]:
        """Singularity report: the thesis's conditions (built-ins), manipulability,
        smallest singular value. ``tol``: rad for angle conditions, m for (A.3c)."""
        qq = self._q(q)
        w, smin = self.manipulability(qq)
        cond = self.singularity_fn(qq, tol) if self.singularity_fn is not None else {}
        return {
            "conditions": cond,
            "singular": bool(any(cond.values())) or smin < 1e-6,
            "manipulability": w,
            "sigma_min": smin,
        }

    def normalized_joints(self, q: ArrayLike) -> FloatArray:
        """(3.66): q_bar = (2 q - (q_max + q_min)) / (q_max - q_min), in [-1, 1] inside."""
        q = np.asarray(q, dtype=float)
        return (2 * q - (self.q_max + self.q_min)) / (self.q_max - self.q_min)

    def joint_margin(self, q: ArrayLike) -> float | FloatArray:
        """Normalised distance to the nearest joint limit: 1 - max_h |q_bar_h| with (3.66).

        1 at the middle of every range, 0 on a limit, negative outside. Works on (N, dof).
        """
        m = 1.0 - np.max(np.abs(self.normalized_joints(q)), axis=-1)
        return float(m) if np.ndim(m) == 0 else m


def _check_poses(H: ArrayLike, tol: float = 1e-6) -> FloatArray:
    """Fast whole-batch validity test; on failure :func:`check_transforms` names the pose."""
    M = np.asarray(H, dtype=float)
    if M.ndim == 3 and M.shape[1:] == (4, 4) and len(M):
        R = M[:, :3, :3]
        G = np.matmul(np.swapaxes(R, 1, 2), R)
        G[:, 0, 0] -= 1.0
        G[:, 1, 1] -= 1.0
        G[:, 2, 2] -= 1.0
        c0, c1, c2 = R[:, :, 0], R[:, :, 1], R[:, :, 2]
        det = (c0[:, 0] * (c1[:, 1] * c2[:, 2] - c1[:, 2] * c2[:, 1])
               - c0[:, 1] * (c1[:, 0] * c2[:, 2] - c1[:, 2] * c2[:, 0])
               + c0[:, 2] * (c1[:, 0] * c2[:, 1] - c1[:, 1] * c2[:, 0]))
        last = M[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])
        # NaN compares False, so "all below tol" also rejects NaN/inf.
        if (np.abs(G).max() <= tol and det.min() > 0 and np.abs(last).max() <= tol
                and np.isfinite(M[:, :3, 3]).all()):
            return M
    return check_transforms(M, field="H")
