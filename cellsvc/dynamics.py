"""Rigid-body dynamics of the cell's robot: inertial model with the tool load, RNEA torques.

The robot's pinocchio model carries the link inertias (built-in LBR iiwa 14: Drake's public
URDF, see ``cellsvc.kinematics.builtins``; URDF robots: their ``<inertial>`` elements). The
cell's ``tool.load`` (mass, centre of mass in the flange frame, principal moments about it
with axes parallel to the flange frame) is rigidly added to the last link, and gravity is
expressed in the robot base frame (a wall or ceiling mounted base tilts it). Joint torques
of any trajectory come from pinocchio's recursive Newton-Euler algorithm (RNEA), one C++
call per sample; friction and motor inertia are not modelled.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from cellsvc.errors import InvalidInput
from cellsvc.kinematics.robot import PerThreadData, RobotModel

FloatArray = NDArray[np.float64]
GRAVITY_W = np.array([0.0, 0.0, -9.81])  # m/s^2, world z up

__all__ = ["DynamicsModel", "dynamics_model", "joint_torques", "load_inertia"]


def load_inertia(mass: float, com: ArrayLike, moments: ArrayLike) -> pin.Inertia:
    """pinocchio spatial inertia of a payload given in the flange frame."""
    return pin.Inertia(float(mass), np.asarray(com, dtype=float),
                       np.diag(np.asarray(moments, dtype=float)))


@dataclass(eq=False)
class DynamicsModel(PerThreadData):
    """A pinocchio model with the tool load on the last link and gravity in the base frame.

    ``tau_max`` is the torque limit in force for the cell (None: no limit known).
    """

    name: str
    model: pin.Model
    tau_max: FloatArray | None
    source: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._tls = threading.local()

    @property
    def dof(self) -> int:
        return int(self.model.nv)

    def rnea(self, q: FloatArray, qd: FloatArray, qdd: FloatArray) -> FloatArray:
        """Joint torques of one state (N m); toppra's ``inv_dyn`` signature."""
        return np.array(pin.rnea(self.model, self.data, q, qd, qdd))

    def torques(self, Q: FloatArray, QD: FloatArray, QDD: FloatArray) -> FloatArray:
        """RNEA over samples (N, dof) -> (N, dof) N m."""
        model, data = self.model, self.data
        out = np.empty((len(Q), self.dof))
        for i in range(len(Q)):
            out[i] = pin.rnea(model, data, Q[i], QD[i], QDD[i])
        return out

    def gravity(self, Q: FloatArray) -> FloatArray:
        """Static (gravity) torques at configurations (N, dof)."""
        model, data = self.model, self.data
        out = np.empty((len(Q), self.dof))
        for i in range(len(Q)):
            out[i] = pin.computeGeneralizedGravity(model, data, Q[i])
        return out


def _with_load(robot: RobotModel, load: Any, gravity_b: FloatArray) -> pin.Model:
    model = robot.model.copy()
    model.gravity = pin.Motion(np.asarray(gravity_b, dtype=float), np.zeros(3))
    if load is not None:
        frame = model.frames[robot.flange_frame_id]
        joint = frame.parentJoint
        # the load is given in the flange frame; the flange sits at frame.placement in the
        # last joint's frame
        model.inertias[joint] = model.inertias[joint] + frame.placement.act(
            load_inertia(load.mass, load.com, load.inertia))
    return model


def dynamics_model(setup_or_model: Any, *, load: Any = None,
                   tau_max: ArrayLike | None = None, base: ArrayLike | None = None
                   ) -> DynamicsModel:
    """The dynamics of a cell's robot (with ``cell.tool.load``) or of a bare robot.

    ``setup_or_model``: a PlanningSetup (``.kin``), a CellKinematics (``.robot``, ``.cell``),
    a Cell, or a RobotModel (then ``load``, ``base`` = H_W_B and ``tau_max`` are given
    here). The cell's ``limits.tau_max`` ("off", a vector, or None for the robot's published
    limits) sets ``tau_max``. InvalidInput when the robot has no inertial parameters.
    """
    robot, cell = _robot_and_cell(setup_or_model)
    if not robot.has_dynamics:
        raise InvalidInput(
            f"robot {robot.name} has no inertial parameters (the built-in KR8 R1620 has "
            "none: supply a URDF with <inertial> for every link)", field="robot")
    if cell is not None:
        load = cell.tool.load if load is None else load
        base = cell.base if base is None else base
        if tau_max is None:
            tau_max = cell_tau_max(cell, robot)
    elif tau_max is None:
        tau_max = robot.tau_max
    R = np.eye(3) if base is None else np.asarray(base, dtype=float)[:3, :3]
    model = _with_load(robot, load, R.T @ GRAVITY_W)
    tau = None if tau_max is None else np.asarray(tau_max, dtype=float)
    if tau is not None and (tau.shape != (robot.dof,) or not np.all(tau > 0)):
        raise InvalidInput(f"tau_max: expected {robot.dof} positive values (N m)",
                           field="limits.tau_max")
    src = {"inertia": robot.info.get("inertia_source"),
           "tau_max": robot.info.get("tau_source") if tau is not None else None,
           "load_kg": None if load is None else float(load.mass)}
    return DynamicsModel(robot.name, model, tau, src)


def cell_tau_max(cell: Any, robot: RobotModel) -> FloatArray | None:
    """The torque limits a cell's timing uses: ``limits.tau_max`` if a vector, none if
    "off", else the robot's published limits (built-in LBR iiwa 14)."""
    t = getattr(cell.limits, "tau_max", None)
    if isinstance(t, str):  # "off"
        return None
    if t is not None:
        return np.asarray(t, dtype=float)
    return None if robot.tau_max is None else np.asarray(robot.tau_max, dtype=float)


def _robot_and_cell(obj: Any) -> tuple[RobotModel, Any]:
    if isinstance(obj, RobotModel):
        return obj, None
    kin = getattr(obj, "kin", None)
    if kin is not None:  # PlanningSetup
        return kin.robot, kin.cell
    if hasattr(obj, "robot") and isinstance(obj.robot, RobotModel):
        return obj.robot, getattr(obj, "cell", None)  # CellKinematics
    from cellsvc.model.cell import Cell

    if isinstance(obj, Cell):
        from cellsvc.planning.setup import cell_kinematics  # the one compiler of a cell

        return cell_kinematics(obj)[0].robot, obj
    raise InvalidInput(f"cannot take dynamics from a {type(obj).__name__}", field="setup")


def joint_torques(setup_or_model: Any, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike
                  ) -> FloatArray:
    """Joint torques (N m) by pinocchio's RNEA for samples q, qd, qdd ((N, dof) or (dof,)).

    ``setup_or_model``: a DynamicsModel, or anything :func:`dynamics_model` takes (the
    cell's tool load is included).
    """
    dyn = setup_or_model if isinstance(setup_or_model, DynamicsModel) \
        else dynamics_model(setup_or_model)
    arrs = [np.asarray(x, dtype=float) for x in (q, qd, qdd)]
    single = arrs[0].ndim == 1
    Q, QD, QDD = (np.atleast_2d(a) for a in arrs)
    for nm, a in zip(("q", "qd", "qdd"), (Q, QD, QDD), strict=True):
        if a.shape != Q.shape or a.shape[1] != dyn.dof or not np.all(np.isfinite(a)):
            raise InvalidInput(f"{nm}: expected finite (N, {dyn.dof}) values matching q",
                               field=nm)
    tau = dyn.torques(Q, QD, QDD)
    return tau[0] if single else tau
