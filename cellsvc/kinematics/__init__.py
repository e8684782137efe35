"""Robot kinematics: built-in KUKA robots, DH/URDF robots, FK/Jacobians on pinocchio,
complete analytic IK, and the augmented kinematics of a cell.

    from cellsvc.kinematics import robot_model, CellKinematics
    r = robot_model("kuka_kr8_r1620")      # or "kuka_lbr_iiwa14_r820", "..._media_flange",
                                           # a RobotSpec, a dict, a .urdf / DH .json path
    H = r.fk(q); sols = r.ik(H)            # every solution incl. 2*pi turn variants
    ck = CellKinematics(cell); Q = ck.ik_path(path.poses)

Joint-value convention: ``q`` are MODEL joint values in radians. For the built-ins they
EQUAL the controller axis values A1..An in radians (same signs, same zero): the pinocchio
models are built in KUKA's axis directions (checked in the tests against KUKA-convention
URDFs the tests write). The thesis's DH table of the KR8 R1620 (Tab. A.2) counts joints
1, 4, 6 the other way (q_DH = [-A1, A2, A3, -A4, A5, -A6], theta3 = q3 - pi/2); that mapping
lives inside the analytic IK (``builtins.KR8_DH.direction``), callers never see it.
``r.to_controller(q)`` is then just radians -> degrees. Custom DH robots use
``DHJoint.controller_sign/controller_offset``; URDF robots are taken to be in controller
convention (prismatic axes: mm).

Frames: ``fk`` gives H_B_E, the controller's flange frame in the robot base frame (KR:
x along the flange normal; iiwa: z along the flange normal). ``joint_frames(q)[i]`` is the
frame of the link moved by joint i+1 (pinocchio joint i+1); ``collision_capsules`` are in
those frames.

IK: 6R ortho-parallel spherical-wrist robots (the KR8 and any DH table of that class,
see :mod:`.spherical_ik`) get the complete vectorised analytic solver; the iiwa gets
:mod:`.iiwa_ik` on a psi grid; everything else the numeric DLS fallback
(:mod:`.numeric_ik`), which is INCOMPLETE. At exact singularities (infinitely many
solutions) one representative is returned.

A ``RobotModel`` shares its pinocchio ``Model``; its ``data`` work buffer is per thread
(pinocchio's Model/Data split), so one model may serve several threads. Built-ins are
cached, their limit arrays are read-only.
"""

from cellsvc.kinematics.cell import CellKinematics, tool_on_flange
from cellsvc.kinematics.factory import robot_model
from cellsvc.kinematics.robot import Capsule, RobotModel, min_distance_filter

__all__ = ["Capsule", "CellKinematics", "RobotModel", "min_distance_filter", "robot_model",
           "tool_on_flange"]
