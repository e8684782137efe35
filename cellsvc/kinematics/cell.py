"""Augmented kinematics of a work cell (thesis 2.1.2).

Flange mounting (2.9):     H_P_T(q) = inv(H_W_P) H_W_B H_B_E(q) H_E_T
Stationary tool (2.10):    H_P_T(q) = H_P_E inv(H_B_E(q)) H_B_W H_W_T
with ``cell.base`` = H_W_B, ``cell.tool.tcp`` = H_E_T (flange) or H_W_T (stationary) and
``cell.workpiece_pose`` = H_W_P (flange) or H_E_P (stationary). The process is executed
when H_P_T = H_P_M, so the flange target is
    flange:     H_B_E = inv(H_W_B) H_W_P H_P_M inv(H_E_T)
    stationary: H_B_E = inv(H_W_B) H_W_T inv(H_P_M) inv(H_E_P)
(see :meth:`CellKinematics.flange_targets`).

This is the one module that reads ``cell.mounting``: it resolves the mounting into constant
frames -- ``H_E_carried`` (what the flange carries: the TCP H_E_T, or the workpiece H_E_P),
``H_B_fixed`` (what stands in the robot base frame: the workpiece H_B_P, or the tool H_B_T)
and ``tool_on_flange`` -- that collision, the optimisation planner, placement and the
post-processors use instead of interpreting ``Tool.tcp`` themselves.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from cellsvc.kinematics.external import AugmentedRobot, ExternalChain
from cellsvc.kinematics.factory import robot_model
from cellsvc.kinematics.robot import FloatArray, RobotModel
from cellsvc.model.cell import Cell
from cellsvc.transforms import check_transforms, inv, skew


def tool_on_flange(cell: Cell) -> bool:
    """True when the flange carries the tool (2.9), False when it carries the workpiece past
    a stationary tool (2.10): the one reading of ``cell.mounting``."""
    return cell.mounting == "flange"


class CellKinematics:
    """Robot + cell frames: flange targets for path poses, H_P_T(q), its Jacobian, IK."""

    def __init__(self, cell: Cell, robot: RobotModel | None = None) -> None:
        self.cell = cell
        r = robot if robot is not None else robot_model(cell.robot)
        lim = cell.limits
        if lim.v_max is not None or lim.a_max is not None or lim.j_max is not None:
            r = r.with_limits(v_max=lim.v_max, a_max=lim.a_max, j_max=lim.j_max)
        self.robot = r
        self.mounting = cell.mounting
        self.tool_on_flange = tool_on_flange(cell)
        # External axes (issue 26): the constant frames below are those at the reference
        # values e_ref (0 clipped to the axis limits); planners that schedule the axes use
        # the *_at methods with per-pose values.
        self.ext = ExternalChain.of(cell)
        self.e_ref = np.clip(np.zeros(self.ext.m), self.ext.lo, self.ext.hi)
        if self.ext.m:
            self.H_W_B = self.ext.H_W_B(self.e_ref)[0]
        else:
            self.H_W_B = np.asarray(cell.base, dtype=float)
        self.H_B_W = inv(self.H_W_B)
        if self.tool_on_flange:
            self.H_E_T = np.asarray(cell.tool.tcp, dtype=float)
            self.H_W_P = (self.ext.H_W_P(self.e_ref)[0] if self.ext.m
                          else np.asarray(cell.workpiece_pose, dtype=float))
            # H_B_E = [inv(H_W_B) H_W_P] H_P_M [inv(H_E_T)]
            self._left = self.H_B_W @ self.H_W_P
            self._right = inv(self.H_E_T)
        else:
            self.H_W_T = np.asarray(cell.tool.tcp, dtype=float)
            self.H_E_P = np.asarray(cell.workpiece_pose, dtype=float)
            # H_P_T = H_P_E inv(H_B_E) H_B_T  =>  H_B_E = H_B_T inv(H_P_M) H_P_E
            self._left = self.H_B_W @ self.H_W_T
            self._right = inv(self.H_E_P)
        # Mounting resolved: the frame on the flange (the controller's $TOOL) and the frame
        # fixed in B (the controller's $BASE relative to the robot base).
        self.H_E_carried = self.H_E_T if self.tool_on_flange else self.H_E_P
        self.H_B_fixed = self._left

    # ------------------------------------------------------------------ external axes
    def left_at(self, E: ArrayLike) -> FloatArray:
        """The frame fixed in B (H_B_P flange, H_B_T stationary) for axis values E (K, m)."""
        H_B_W = inv(self.ext.H_W_B(E))
        if self.tool_on_flange:
            return H_B_W @ self.ext.H_W_P(E)
        return H_B_W @ self.H_W_T

    def flange_targets_at(self, H_P_M: ArrayLike, E: ArrayLike) -> FloatArray:
        """H_B_E for each path pose (N, 4, 4) with the external axes at E (N, m)."""
        M = check_transforms(np.asarray(H_P_M, dtype=float), field="H_P_M")
        L = self.left_at(E)
        if self.tool_on_flange:
            return L @ M @ self._right
        return L @ inv(M) @ self._right

    def flange_targets_grouped(self, H_P_M: FloatArray, E: ArrayLike) -> FloatArray:
        """H_B_E for (K, S, 4, 4) targets, group k with the external axes at E[k] (the
        graph planner's rungs of one pose); products of validated transforms."""
        L = self.left_at(E)[:, None]
        if self.tool_on_flange:
            return L @ H_P_M @ self._right
        return L @ inv(H_P_M) @ self._right

    def tcp_in_workpiece_at(self, Q: ArrayLike, E: ArrayLike) -> FloatArray:
        """H_P_T for robot joints Q (K, n) and external axes E (K, m): (K, 4, 4)."""
        H_B_E = self.robot.fk_batch(np.asarray(Q, dtype=float))
        L = self.left_at(E)
        if self.tool_on_flange:
            return inv(L) @ H_B_E @ self.H_E_T
        return self._right @ inv(H_B_E) @ L

    def tcp_in_workpiece_augmented(self, QE: ArrayLike) -> FloatArray:
        """H_P_T for rows [q, e] (K, n + m): the timing stage's view of the joints."""
        A = np.asarray(QE, dtype=float)
        n = self.robot.dof
        return self.tcp_in_workpiece_at(A[:, :n], A[:, n:])

    def augmented(self) -> AugmentedKinematics:
        """The robot + external axes as one n + m joint chain (timing, fidelity, posts)."""
        return AugmentedKinematics(self)

    # ------------------------------------------------------------------ targets
    def flange_targets(self, H_P_M: ArrayLike, *, check: bool = True) -> FloatArray:
        """H_B_E for each path pose (N, 4, 4) such that H_P_T = H_P_M (``check=False``: the
        caller built valid transforms, e.g. products of validated ones)."""
        M = np.asarray(H_P_M, dtype=float)
        single = M.ndim == 2
        M = M[None] if single else M
        if check:
            M = check_transforms(M, field="H_P_M")
        if self.tool_on_flange:
            out = self._left @ M @ self._right
        else:
            out = self._left @ inv(M) @ self._right
        return out[0] if single else out

    def tcp_in_workpiece(self, q: ArrayLike) -> FloatArray:
        """H_P_T(q) by (2.9) or (2.10)."""
        H_B_E = self.robot.fk(q)
        return self._tcp_from_flange(H_B_E)

    def tcp_in_workpiece_batch(self, Q: ArrayLike) -> FloatArray:
        return self._tcp_from_flange(self.robot.fk_batch(Q))

    def _tcp_from_flange(self, H_B_E: FloatArray) -> FloatArray:
        if self.tool_on_flange:
            return inv(self._left) @ H_B_E @ self.H_E_T
        return self._right @ inv(H_B_E) @ self._left

    # ------------------------------------------------------------------ Jacobian
    def jacobian_tcp(self, q: ArrayLike) -> FloatArray:
        """Geometric Jacobian of the twist of T relative to P, expressed in P, rows [v; w].

        Flange tool: the TCP moves with E, P is fixed: J = diag(R_P_B, R_P_B) Shift J_E.
        Stationary tool: P moves with E, T is fixed: the relative twist is the negative
        of the flange's, seen from P: J = -diag(R_P_B, R_P_B) Shift J_E; in both cases
        Shift = [[I, -S(p_T - p_E)], [0, I]] moves the linear velocity from E to T (in B).
        """
        qq = np.asarray(q, dtype=float)
        J = self.robot.jacobian(qq)
        H_B_E = self.robot.fk(qq)
        p_E = H_B_E[:3, 3]
        if self.tool_on_flange:
            p_T = (H_B_E @ self.H_E_T)[:3, 3]
            R_B_P = self._left[:3, :3]
            sign = 1.0
        else:
            p_T = self._left[:3, 3]
            R_B_P = (H_B_E @ self.H_E_P)[:3, :3]
            sign = -1.0
        Jv = J[:3] - skew(p_T - p_E) @ J[3:]
        R = R_B_P.T
        return sign * np.vstack([R @ Jv, R @ J[3:]])

    # ------------------------------------------------------------------ IK
    def ik_path(self, H_P_M: ArrayLike, psi_step: float | None = None,
                q_dist: float | None = None) -> list[FloatArray]:
        """All IK solutions (within limits) for every path pose; one (k_i, dof) per pose."""
        targets = self.flange_targets(H_P_M)
        if targets.ndim == 2:
            targets = targets[None]
        return self.robot.ik_batch(targets, psi_step=psi_step, q_dist=q_dist)


class AugmentedKinematics:
    """View of a :class:`CellKinematics` whose joints are [q (n), e (m)]: the robot with
    the external axes appended (issue 26). ``tcp_in_workpiece_batch`` takes (K, n + m)."""

    def __init__(self, base: CellKinematics) -> None:
        self.base = base
        self.cell = base.cell
        self.ext = base.ext
        self.robot = AugmentedRobot(base.robot, base.ext)
        self.tool_on_flange = base.tool_on_flange

    def tcp_in_workpiece_batch(self, QE: ArrayLike) -> FloatArray:
        return self.base.tcp_in_workpiece_augmented(QE)

    def tcp_in_workpiece(self, qe: ArrayLike) -> FloatArray:
        return self.base.tcp_in_workpiece_augmented(np.atleast_2d(qe))[0]
