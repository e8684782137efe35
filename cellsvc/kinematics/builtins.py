"""Built-in robots: KUKA KR8 R1620 (KR CYBERTECH nano) and KUKA LBR iiwa 14 R820.

Geometry and limits from the thesis, Appendix A (Tab. A.1, A.2). The pinocchio models are
built in KUKA's axis directions (the ROS-Industrial / KUKA descriptions: link frames
parallel to the base at q = 0), so model joint values equal the controller's A1..An in
radians and the flange frame is the controller's:

* KR8 R1620: flange x along the flange normal (KRC convention, = URDF ``flange`` link).
  The thesis DH table has its joint 1, 4 and 6 axes opposite to KUKA's A1, A4, A6, i.e.
  ``q_DH = diag(-1, 1, 1, -1, 1, -1) A`` (theta3 = q3 - pi/2 as in the table), and its last
  DH frame has z along the flange normal: H_6^E = [[0,0,1],[0,-1,0],[1,0,0]]. The analytic
  IK works on that DH table with these directions (see ``KR8_DH``), so it returns KUKA
  axis values directly.
* LBR iiwa 14 R820: all joints about their local z in KUKA's (and Drake's) directions,
  q = 0 straight up, flange z along the flange normal. Standard flange 126 mm past A6
  (KUKA, Drake, ROS-Industrial); the thesis's rows 7-8 (81 + 71 = 152 mm) match a media
  flange, offered as ``kuka_lbr_iiwa14_r820_media_flange``. Row 9 (the 150 mm pen) is a
  tool, not part of the robot.

Acceleration and jerk limits are NOT in the thesis (nor in the public KUKA descriptions).
Documented conservative defaults: ``a_max = 2 * v_max`` per second (full speed after 0.5 s)
and ``j_max = 10 * a_max`` per second; cells override them via ``Cell.limits``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from cellsvc.kinematics.dh import DHChain
from cellsvc.units import DEG as _DEG

FloatArray = NDArray[np.float64]

DEG = _DEG  # rad per degree (cellsvc.units)
ACC_FACTOR = 2.0  # a_max = ACC_FACTOR * v_max  [1/s]
JERK_FACTOR = 10.0  # j_max = JERK_FACTOR * a_max [1/s]

# ---------------------------------------------------------------- KR8 R1620 (Tab. A.2)
KR8_Q_MIN = np.array([-170, -185, -137, -185, -120, -350]) * DEG
KR8_Q_MAX = np.array([170, 65, 163, 185, 120, 350]) * DEG
KR8_V_MAX = np.array([220, 210, 270, 381, 311, 492]) * DEG
KR8_A1, KR8_A2, KR8_A3 = 0.150, 0.810, 0.020
KR8_D1, KR8_D4, KR8_D6 = 0.450, 0.660, 0.080

KR8_DH = DHChain(
    d=np.array([KR8_D1, 0, 0, KR8_D4, 0, KR8_D6]),
    a=np.array([KR8_A1, KR8_A2, KR8_A3, 0, 0, 0]),
    alpha=np.array([-90, 0, -90, 90, -90, 0]) * DEG,
    theta_offset=np.array([0, 0, -90, 0, 0, 0]) * DEG,
    direction=np.array([-1, 1, 1, -1, 1, -1]),
    flange=np.array([[0.0, 0, 1, 0], [0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1]]),
)

# KUKA-convention joint chain (as the ROS-Industrial KR CYBERTECH nano xacro, upper arm
# 0.81 m): (origin xyz in parent link frame, axis). All origins have rpy = 0.
KR8_JOINTS: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = [
    ((0.0, 0.0, KR8_D1), (0, 0, -1)),
    ((KR8_A1, 0.0, 0.0), (0, 1, 0)),
    ((KR8_A2, 0.0, 0.0), (0, 1, 0)),
    ((0.0, 0.0, KR8_A3), (-1, 0, 0)),
    ((KR8_D4, 0.0, 0.0), (0, 1, 0)),
    ((KR8_D6, 0.0, 0.0), (-1, 0, 0)),
]

# ---------------------------------------------------------------- LBR iiwa 14 R820 (Tab. A.1)
IIWA_Q_MIN = np.array([-170, -120, -170, -120, -170, -120, -175]) * DEG
IIWA_Q_MAX = -IIWA_Q_MIN
IIWA_V_MAX = np.array([85, 85, 100, 75, 130, 135, 135]) * DEG
IIWA_D_BS, IIWA_D_SE, IIWA_D_EW = 0.360, 0.420, 0.400
IIWA_D_WF_STANDARD = 0.126
IIWA_D_WF_MEDIA = 0.152
# Joint positions along the arm (KUKA/Drake): A1 0.1575, A2 0.36, A3 0.5645, A4 0.78,
# A5 0.9645, A6 1.18, A7 1.261 above the base. Axes in KUKA directions (A2, A6 about +y,
# A4 about -y at q = 0).
IIWA_JOINTS: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = [
    ((0.0, 0.0, 0.1575), (0, 0, 1)),
    ((0.0, 0.0, 0.2025), (0, 1, 0)),
    ((0.0, 0.0, 0.2045), (0, 0, 1)),
    ((0.0, 0.0, 0.2155), (0, -1, 0)),
    ((0.0, 0.0, 0.1845), (0, 0, 1)),
    ((0.0, 0.0, 0.2155), (0, 1, 0)),
    ((0.0, 0.0, 0.0810), (0, 0, 1)),
]
# Published maximum joint torques of the LBR iiwa 14 R820 (KUKA's technical data; the same
# values are the ``effort`` limits of Drake's and iiwa_stack's iiwa14 URDFs), N m.
IIWA_TAU_MAX = np.array([320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0])
# Inertial parameters per moving link: (mass kg, centre of mass m, principal moments kg m^2
# about the centre of mass), expressed in OUR link frames (parallel to the base at q = 0,
# origin on the joint). Source: Drake's iiwa14_no_collision.urdf (BSD-3; RobotLocomotion/drake
# commit 7abea0556ede980a5077fe1a8cfbae59b57c7c27, manipulation/models/iiwa_description,
# itself derived from SalvoVirga/iiwa_stack with Drake's revised masses). Drake's link
# frames are rotated against ours (e.g. its link 2 frame is turned by rpy (pi/2, 0, pi)):
# each <inertial> was moved to the world at q = 0 with pinocchio and re-expressed in our
# frame of the same link, so CoM components and the moment axes are permuted accordingly.
# All products of inertia are zero in the source (and stay zero: the rotations permute
# axes). Total moving mass 25.6 kg.
IIWA_INERTIA: list[tuple[float, tuple[float, float, float], tuple[float, float, float]]] = [
    (5.76, (0.0, -0.03, 0.12), (0.033, 0.0333, 0.0123)),
    (6.35, (-0.0003, 0.042, 0.059), (0.0305, 0.011, 0.0304)),
    (3.5, (0.0, 0.03, 0.13), (0.025, 0.0238, 0.0076)),
    (3.5, (0.0, -0.034, 0.067), (0.017, 0.006, 0.0164)),
    (3.5, (-0.0001, -0.021, 0.076), (0.01, 0.0087, 0.00449)),
    (1.8, (0.0, 0.0004, 0.0006), (0.0049, 0.0036, 0.0047)),
    (1.2, (0.0, 0.0, 0.02), (0.001, 0.001, 0.001)),
]
IIWA_INERTIA_SOURCE = ("Drake iiwa14_no_collision.urdf (RobotLocomotion/drake 7abea05), "
                       "re-expressed in cellsvc's link frames")
IIWA_TAU_SOURCE = "KUKA LBR iiwa 14 R820 technical data (= Drake/iiwa_stack URDF effort)"


def _joint_model(axis: Sequence[float]) -> pin.JointModel:
    ax = tuple(round(v) for v in axis)
    table = {(1, 0, 0): pin.JointModelRX, (0, 1, 0): pin.JointModelRY,
             (0, 0, 1): pin.JointModelRZ}
    if ax in table:
        return table[ax]()
    return pin.JointModelRevoluteUnaligned(np.asarray(axis, dtype=float))


def chain_model(
    name: str,
    joints: Sequence[tuple[Sequence[float], Sequence[float]]],
    flange: FloatArray,
    q_min: FloatArray,
    q_max: FloatArray,
    v_max: FloatArray,
    inertias: Sequence[tuple[float, Sequence[float], Sequence[float]]] | None = None,
    tau_max: FloatArray | None = None,
) -> tuple[pin.Model, int]:
    """A pinocchio model of a revolute chain given by joint origins (rpy = 0) and axes.

    ``flange`` is the pose of the flange frame in the last link frame. ``inertias``: per
    link (mass, centre of mass, principal moments about it along the link axes); without
    them every link gets pinocchio's unit placeholder (kinematics only, no dynamics).
    """
    model = pin.Model()
    model.name = name
    parent = 0
    for i, (xyz, axis) in enumerate(joints):
        placement = pin.SE3(np.eye(3), np.asarray(xyz, dtype=float))
        jid = model.addJoint(
            parent, _joint_model(axis), placement, f"joint_a{i + 1}",
            np.array([1e3 if tau_max is None else float(tau_max[i])]), np.array([v_max[i]]),
            np.array([q_min[i]]), np.array([q_max[i]]),
        )
        if inertias is None:
            inertia = pin.Inertia.Identity()
        else:
            mass, com, moments = inertias[i]
            inertia = pin.Inertia(float(mass), np.asarray(com, dtype=float),
                                  np.diag(np.asarray(moments, dtype=float)))
        model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        model.addFrame(pin.Frame(f"link_{i + 1}", jid, pin.SE3.Identity(), pin.FrameType.BODY))
        parent = jid
    fid = model.addFrame(pin.Frame("flange", parent, pin.SE3(flange), pin.FrameType.OP_FRAME))
    return model, fid


def default_a_max(v_max: FloatArray) -> FloatArray:
    return ACC_FACTOR * np.asarray(v_max, dtype=float)


def default_j_max(a_max: FloatArray) -> FloatArray:
    return JERK_FACTOR * np.asarray(a_max, dtype=float)


BUILTIN_NAMES = (
    "kuka_kr8_r1620",
    "kuka_lbr_iiwa14_r820",
    "kuka_lbr_iiwa14_r820_media_flange",
)
