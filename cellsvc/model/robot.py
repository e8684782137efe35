"""Robot descriptions as data: a built-in name, a DH table, or URDF text.

The kinematics package turns a :class:`RobotSpec` into a pinocchio model
(``cellsvc.kinematics.robot_model``). Units: metres, radians, rad/s, rad/s^2, rad/s^3.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from cellsvc.errors import InvalidInput
from cellsvc.files import local_files_allowed, urdf_file_references
from cellsvc.model._types import Transform
from cellsvc.validation import (
    MAX_JOINT_ACCEL,
    MAX_JOINT_JERK,
    MAX_JOINT_SPEED,
    check_bounded,
    check_xml,
)

MAX_URDF_BYTES = 2_000_000


class DHJoint(BaseModel):
    """One row of a standard DH table (Craig's classic form, as thesis Tab. A.2).

    ``theta = sign * q + theta_offset`` is not used: the model joint value ``q`` enters as
    ``theta = q + theta_offset``; the mapping to the controller's axis value is
    ``axis = controller_sign * q + controller_offset`` (radians).
    """

    model_config = ConfigDict(extra="forbid")

    d: float
    a: float
    alpha: float
    theta_offset: float = 0.0
    q_min: float
    q_max: float
    v_max: float = Field(gt=0)
    a_max: float | None = Field(default=None, gt=0)
    j_max: float | None = Field(default=None, gt=0)
    controller_sign: Literal[1, -1] = 1
    controller_offset: float = 0.0

    @model_validator(mode="after")
    def _limits(self) -> DHJoint:
        for name in ("d", "a", "alpha", "theta_offset", "q_min", "q_max", "v_max"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if not self.q_min < self.q_max:
            raise ValueError(f"q_min ({self.q_min}) must be < q_max ({self.q_max})")
        _check_dynamics(self.v_max, self.a_max, self.j_max)
        return self


class DHRobotSpec(BaseModel):
    """A custom robot from a DH table (JSON upload)."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["dh"] = "dh"
    name: str = Field(min_length=1, max_length=64)
    joints: list[DHJoint] = Field(min_length=1, max_length=12)
    # Pose of the controller's flange frame in the last DH frame (KUKA: x along the flange
    # normal). Identity means "the DH frame is the flange".
    flange: Transform = Field(default_factory=lambda: np.eye(4))
    # "spherical_wrist" enables the analytic all-solution IK (6R, Pieper).
    solver: Literal["auto", "spherical_wrist", "numeric"] = "auto"


class URDFRobotSpec(BaseModel):
    """A custom robot from URDF text (pinocchio's parser); revolute/prismatic chains only."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["urdf"] = "urdf"
    name: str = Field(min_length=1, max_length=64)
    urdf: str = Field(min_length=1)
    base_link: str | None = None
    tip_link: str
    # Extra limits URDF does not carry.
    a_max: list[float] | None = None
    j_max: list[float] | None = None

    @field_validator("urdf")
    @classmethod
    def _size(cls, v: str) -> str:
        if len(v.encode()) > MAX_URDF_BYTES:
            raise ValueError(f"URDF larger than {MAX_URDF_BYTES} bytes")
        try:
            check_xml(v, "urdf")  # XXE/entity bombs refused at creation, not in the job
        except InvalidInput as exc:
            raise ValueError(exc.message.removeprefix("urdf: ")) from None
        if not local_files_allowed() and urdf_file_references(v):
            # package://, file:// and paths resolve on the host that loads the URDF
            raise ValueError("URDF names mesh files (filename=...); the service reads no "
                             "files of its host: remove the <mesh> elements (collision "
                             "geometry is the robot's capsules)")
        return v

    @model_validator(mode="after")
    def _bounds(self) -> URDFRobotSpec:
        _check_dynamics(None, self.a_max, self.j_max)
        return self


def _check_dynamics(v_max: Any, a_max: Any, j_max: Any) -> None:
    # Finite is not enough: 1e308 passes isfinite and overflows the first product.
    for name, val, upper in (("v_max", v_max, MAX_JOINT_SPEED), ("a_max", a_max, MAX_JOINT_ACCEL),
                             ("j_max", j_max, MAX_JOINT_JERK)):
        if val is not None:
            check_bounded(val, name, upper)


# Built-in robots and their number of axes (the model layer must not import pinocchio; the
# kinematics factory builds exactly these names).
BUILTIN_DOF: dict[str, int] = {
    "kuka_kr8_r1620": 6,
    "kuka_lbr_iiwa14_r820": 7,
    "kuka_lbr_iiwa14_r820_media_flange": 7,
}


class BuiltinRobotSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: Literal["builtin"] = "builtin"
    name: str = Field(description="e.g. kuka_kr8_r1620, kuka_lbr_iiwa14_r820")


RobotSpec = BuiltinRobotSpec | DHRobotSpec | URDFRobotSpec
