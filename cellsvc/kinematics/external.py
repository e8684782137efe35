"""Kinematic chain of a cell's external axes (issue 26): a linear track carrying the robot
base, rotary tables (one or a chain of two) carrying the workpiece.

For axis values e = (e_1..e_m) (SI: m, rad) in the order of ``cell.external_axes``:

    H_W_B(e) = prod_{i carries robot}     pose_i @ J_i(e_i)   @ cell.base
    H_W_P(e) = prod_{i carries workpiece} pose_i @ J_i(e_i)   @ cell.workpiece_pose

with J_i = Trans(axis_i e_i) (linear) or Rot(axis_i, e_i) (rotary, Rodrigues). Each axis's
``pose`` is its mounting frame in the moving frame of the previous axis carrying the same
thing (the first one: in W). Without axes carrying the robot, H_W_B = cell.base; without
axes carrying the workpiece, H_W_P = cell.workpiece_pose (so a cell without external axes
is the cell of before).

Controller values (KRL E1..E6): mm for linear, deg for rotary, times the axis's
``controller_sign`` plus ``controller_offset`` (:meth:`ExternalChain.to_controller`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cellsvc.model.cell import Cell, ExternalAxis

FloatArray = NDArray[np.float64]


def _joint_batch(ax: ExternalAxis, e: FloatArray) -> FloatArray:
    """J_i(e) for every value of ``e`` (K,): (K, 4, 4)."""
    a = np.asarray(ax.axis, dtype=float)
    K = len(e)
    out = np.tile(np.eye(4), (K, 1, 1))
    if ax.type == "linear":
        out[:, :3, 3] = e[:, None] * a[None]
        return out
    c, s = np.cos(e), np.sin(e)
    S = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    aa = np.outer(a, a)
    out[:, :3, :3] = (c[:, None, None] * np.eye(3) + s[:, None, None] * S
                      + (1.0 - c)[:, None, None] * aa)
    return out


@dataclass(frozen=True, eq=False)
class ExternalChain:
    """The cell's external axes compiled: frames for batches of axis values, limits."""

    axes: tuple[ExternalAxis, ...]
    H_base: FloatArray  # cell.base: H of B in the last robot-carrying axis frame (or W)
    H_part: FloatArray  # cell.workpiece_pose, likewise for the workpiece

    @classmethod
    def of(cls, cell: Cell) -> ExternalChain:
        return cls(tuple(cell.external_axes), np.asarray(cell.base, float),
                   np.asarray(cell.workpiece_pose, float))

    @property
    def m(self) -> int:
        return len(self.axes)

    @property
    def names(self) -> list[str]:
        return [a.name for a in self.axes]

    @property
    def controller_names(self) -> list[str]:
        return [a.controller_name for a in self.axes]

    @property
    def lo(self) -> FloatArray:
        return np.array([a.limits[0] for a in self.axes], dtype=float)

    @property
    def hi(self) -> FloatArray:
        return np.array([a.limits[1] for a in self.axes], dtype=float)

    @property
    def v_max(self) -> FloatArray:
        return np.array([a.v_max for a in self.axes], dtype=float)

    @property
    def a_max(self) -> FloatArray:
        return np.array([a.a_max for a in self.axes], dtype=float)

    @property
    def j_max(self) -> FloatArray:
        return np.array([a.jerk for a in self.axes], dtype=float)

    def indices(self, carries: str) -> list[int]:
        return [i for i, a in enumerate(self.axes) if a.carries == carries]

    @property
    def moves_base(self) -> bool:
        return bool(self.indices("robot"))

    @property
    def moves_part(self) -> bool:
        return bool(self.indices("workpiece"))

    def _values(self, E: ArrayLike) -> FloatArray:
        a = np.asarray(E, dtype=float)
        a = a[None] if a.ndim == 1 else a
        if a.ndim != 2 or a.shape[1] != self.m:
            raise ValueError(f"external axis values: expected (K, {self.m}), got {a.shape}")
        return a

    def _carried(self, E: FloatArray, carries: str, H_end: FloatArray,
                 upto: int | None = None) -> FloatArray:
        K = len(E)
        H = np.tile(np.eye(4), (K, 1, 1))
        for i in self.indices(carries):
            if upto is not None and i >= upto:
                break
            ax = self.axes[i]
            H = H @ np.asarray(ax.pose, float) @ _joint_batch(ax, E[:, i])
        return H if upto is not None else H @ H_end

    def H_W_B(self, E: ArrayLike) -> FloatArray:
        """Robot base in W for every row of E: (K, 4, 4)."""
        return self._carried(self._values(E), "robot", self.H_base)

    def H_W_P(self, E: ArrayLike) -> FloatArray:
        """Workpiece frame in W for every row of E: (K, 4, 4)."""
        return self._carried(self._values(E), "workpiece", self.H_part)

    def axis_frame(self, i: int, E: ArrayLike) -> FloatArray:
        """The moving frame of axis i (after its joint) in W: where its carriage / table
        body sits. (K, 4, 4)."""
        Ev = self._values(E)
        ax = self.axes[i]
        H = self._carried(Ev, ax.carries, np.eye(4), upto=i)
        return H @ np.asarray(ax.pose, float) @ _joint_batch(ax, Ev[:, i])

    def within_limits(self, E: ArrayLike, tol: float = 1e-9) -> bool:
        Ev = self._values(E)
        return bool(np.all(Ev >= self.lo - tol) and np.all(Ev <= self.hi + tol))

    def check_limits(self, E: ArrayLike, quantity: str = "external axes") -> None:
        """InvalidInput naming the axis, its controller name, the row and the unit."""
        from cellsvc.errors import InvalidInput

        Ev = self._values(E)
        bad = (Ev < self.lo - 1e-9) | (Ev > self.hi + 1e-9)
        if not bad.any():
            return
        k, j = (int(x) for x in np.argwhere(bad)[0])
        ax = self.axes[j]
        unit = "m" if ax.type == "linear" else "rad"
        raise InvalidInput(
            f"{quantity}: row {k}: {ax.name} ({ax.controller_name}) = {Ev[k, j]:.6g} {unit} is "
            f"outside its limits [{self.lo[j]:.6g}, {self.hi[j]:.6g}] {unit}",
            field=quantity, details={"pose_index": k, "axis": ax.controller_name,
                                     "value": float(Ev[k, j]), "unit": unit})

    def to_controller(self, E: ArrayLike) -> FloatArray:
        """Controller values (K, m): mm (linear) / deg (rotary), sign and offset applied."""
        Ev = self._values(E)
        out = np.empty_like(Ev)
        for i, ax in enumerate(self.axes):
            scale = 1000.0 if ax.type == "linear" else 180.0 / np.pi
            out[:, i] = ax.controller_sign * Ev[:, i] * scale + ax.controller_offset
        return out

    def from_controller(self, C: ArrayLike) -> FloatArray:
        """Inverse of :meth:`to_controller` (SI values from E1.. in mm / deg)."""
        Cv = self._values(C)
        out = np.empty_like(Cv)
        for i, ax in enumerate(self.axes):
            scale = 1000.0 if ax.type == "linear" else 180.0 / np.pi
            out[:, i] = (Cv[:, i] - ax.controller_offset) / (ax.controller_sign * scale)
        return out

    def mid(self) -> FloatArray:
        """The middle of every axis's range (m,)."""
        return 0.5 * (self.lo + self.hi)


def cell_at(cell: Cell, e: ArrayLike) -> Cell:
    """The equivalent fixed cell with the external axes at ``e`` (m,): base = H_W_B(e),
    workpiece_pose = H_W_P(e), the carriage / table bodies added as obstacles at their
    poses, no external axes. Collision worlds per axis value are built from it."""
    ch = ExternalChain.of(cell)
    ev = np.asarray(e, dtype=float).reshape(1, ch.m)
    upd: dict[str, object] = {"external_axes": []}
    if ch.moves_base:
        upd["base"] = ch.H_W_B(ev)[0]
    if ch.moves_part:
        upd["workpiece_pose"] = ch.H_W_P(ev)[0]
    extra = []
    for i, ax in enumerate(ch.axes):
        if ax.body is None:
            continue
        H = ch.axis_frame(i, ev)[0] @ np.asarray(ax.body.pose, float)
        extra.append(ax.body.model_copy(update={"name": f"{ax.name}:{ax.body.name}",
                                                "pose": H}))
    if extra:
        upd["obstacles"] = [*cell.obstacles, *extra]
    return cell.model_copy(update=upd)


class AugmentedRobot:
    """The robot's joints followed by the external axes, as the timing stage and the
    post-processors see them: n + m joints with their limits and controller units (the
    external columns converted by :meth:`ExternalChain.to_controller`). No dynamics (the
    axes' drives are not modelled: torque-limited timing is off with external axes)."""

    has_dynamics = False
    tau_max = None

    def __init__(self, robot: object, chain: ExternalChain) -> None:
        self.base_robot = robot
        self.chain = chain
        r = robot
        self.n = int(r.dof)  # type: ignore[attr-defined]
        self.dof = self.n + chain.m
        self.name = str(r.name)  # type: ignore[attr-defined]
        self.q_min = np.concatenate([np.asarray(r.q_min, float), chain.lo])  # type: ignore
        self.q_max = np.concatenate([np.asarray(r.q_max, float), chain.hi])  # type: ignore
        self.v_max = np.concatenate([np.asarray(r.v_max, float), chain.v_max])  # type: ignore
        self.a_max = np.concatenate([np.asarray(r.a_max, float), chain.a_max])  # type: ignore
        self.j_max = np.concatenate([np.asarray(r.j_max, float), chain.j_max])  # type: ignore
        lin = [self.n + i for i, a in enumerate(chain.axes) if a.type == "linear"]
        self.prismatic = tuple(sorted({*getattr(r, "prismatic", ()), *lin}))
        self.redundancy = getattr(r, "redundancy", 0)

    def to_controller(self, q: ArrayLike) -> FloatArray:
        Q = np.asarray(q, dtype=float)
        single = Q.ndim == 1
        Q = np.atleast_2d(Q)
        rob = np.asarray(self.base_robot.to_controller(Q[:, :self.n]),  # type: ignore
                         dtype=float).reshape(len(Q), self.n)
        out = np.hstack([rob, self.chain.to_controller(Q[:, self.n:])])
        return out[0] if single else out

    def from_controller(self, a: ArrayLike) -> FloatArray:
        A = np.asarray(a, dtype=float)
        single = A.ndim == 1
        A = np.atleast_2d(A)
        rob = np.asarray(self.base_robot.from_controller(A[:, :self.n]),  # type: ignore
                         dtype=float).reshape(len(A), self.n)
        out = np.hstack([rob, self.chain.from_controller(A[:, self.n:])])
        return out[0] if single else out
