"""URDF robots via pinocchio's URDF parser: serial revolute/prismatic chains only.

The chain from ``base_link`` (default: the URDF root) to ``tip_link`` becomes the model;
every other joint is locked at 0 (``buildReducedModel``). The tip link's frame is the
flange frame, and the model joint values are taken to be the controller's axis values
(URDF in controller convention, as the ROS-Industrial KUKA descriptions are).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

from cellsvc.errors import InvalidInput
from cellsvc.kinematics.builtins import default_a_max, default_j_max
from cellsvc.kinematics.capsules import chain_capsules
from cellsvc.kinematics.robot import RobotModel
from cellsvc.model.robot import URDFRobotSpec
from cellsvc.validation import check_xml

SUPPORTED = {"revolute", "prismatic", "fixed"}


def _parse(text: str) -> ET.Element:
    root = check_xml(text, "robot.urdf")  # defusedxml: no entities, no external loads
    if root.tag != "robot":
        raise InvalidInput("URDF root element must be <robot>", field="robot.urdf")
    return root


def guess_tip_link(text: str) -> str:
    """'flange', else 'tool0', else the only leaf link."""
    root = _parse(text)
    links = [e.get("name") for e in root.findall("link")]
    for name in ("flange", "tool0"):
        if name in links:
            return name
    parents = {j.find("parent").get("link") for j in root.findall("joint")  # type: ignore[union-attr]
               if j.find("parent") is not None}
    leaves = [n for n in links if n not in parents]
    if len(leaves) == 1 and leaves[0]:
        return leaves[0]
    raise InvalidInput("cannot tell the tip link of the URDF; name it (tip_link)",
                       field="robot.tip_link")


def _chain(root: ET.Element, base: str, tip: str) -> list[ET.Element]:
    by_child: dict[str, ET.Element] = {}
    for j in root.findall("joint"):
        c = j.find("child")
        p = j.find("parent")
        if c is None or p is None:
            raise InvalidInput(f"joint {j.get('name')!r} lacks parent/child", field="robot.urdf")
        by_child[c.get("link", "")] = j
    links = {e.get("name") for e in root.findall("link")}
    if tip not in links:
        raise InvalidInput(f"tip link {tip!r} not found in the URDF", field="robot.tip_link")
    if base not in links:
        raise InvalidInput(f"base link {base!r} not found in the URDF", field="robot.base_link")
    chain = []
    cur = tip
    while cur != base:
        j = by_child.get(cur)
        if j is None:
            raise InvalidInput(f"tip link {tip!r} is not below base link {base!r}",
                               field="robot.tip_link")
        chain.append(j)
        cur = j.find("parent").get("link", "")  # type: ignore[union-attr]
        if len(chain) > 1000:
            raise InvalidInput("URDF joint graph has a cycle", field="robot.urdf")
    return chain[::-1]


def urdf_robot(spec: URDFRobotSpec) -> RobotModel:
    text = spec.urdf
    root = _parse(text)
    links = [e.get("name") for e in root.findall("link")]
    children = {j.find("child").get("link") for j in root.findall("joint")  # type: ignore[union-attr]
                if j.find("child") is not None}
    roots = [n for n in links if n not in children]
    base = spec.base_link or (roots[0] if len(roots) == 1 else None)
    if base is None:
        raise InvalidInput("URDF has no single root link; name base_link",
                           field="robot.base_link")
    chain = _chain(root, base, spec.tip_link)
    movable = []
    for j in chain:
        jt = j.get("type", "")
        name = j.get("name", "")
        if jt not in SUPPORTED:
            raise InvalidInput(
                f"joint {name!r} has unsupported type {jt!r} (revolute, prismatic and fixed "
                "are supported; continuous/planar/floating are not)",
                field=f"robot.urdf.joint[{name}]",
            )
        if jt == "fixed":
            continue
        lim = j.find("limit")
        if lim is None or lim.get("lower") is None or lim.get("upper") is None \
                or lim.get("velocity") is None:
            raise InvalidInput(f"joint {name!r} needs <limit lower upper velocity>",
                               field=f"robot.urdf.joint[{name}]")
        movable.append(name)
    if not movable:
        raise InvalidInput("the chain has no movable joint", field="robot.urdf")
    # pinocchio's parser prints to stderr on some errors; strip the XML declaration so it
    # accepts text with an encoding attribute.
    xml = re.sub(r"^\s*<\?xml[^>]*\?>", "", text)
    try:
        full = pin.buildModelFromXML(xml)
    except Exception as exc:  # pinocchio raises RuntimeError/ValueError variants
        raise InvalidInput(f"pinocchio could not parse the URDF: {exc}",
                           field="robot.urdf") from exc
    lock = [full.getJointId(n) for n in full.names[1:] if n not in movable]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    # Reorder check: the reduced model's joints must be exactly the chain, in order.
    names = list(model.names[1:])
    if names != movable:
        raise InvalidInput(f"URDF chain joints {movable} do not form the model {names}",
                           field="robot.urdf")
    if model.nq != len(movable):
        raise InvalidInput("URDF chain has joints with more than one coordinate",
                           field="robot.urdf")
    # The base link frame must be the model's world: if base_link is not the URDF root,
    # express everything relative to base_link.
    fid = model.getFrameId(spec.tip_link)
    if fid >= len(model.frames):
        raise InvalidInput(f"tip link {spec.tip_link!r} not found", field="robot.tip_link")
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    if base != (roots[0] if roots else base):
        bid = model.getFrameId(base)
        H_root_base = data.oMf[bid]
        if model.frames[bid].parentJoint != 0:
            raise InvalidInput("base_link must not move with a joint of the chain",
                               field="robot.base_link")
        # Re-anchor the first joints' placements (children of the universe).
        inv_b = H_root_base.inverse()
        for j in range(1, model.njoints):
            if model.parents[j] == 0:
                model.jointPlacements[j] = inv_b * model.jointPlacements[j]
        for f in model.frames:
            if f.parentJoint == 0:
                f.placement = inv_b * f.placement
    q_min = np.array(model.lowerPositionLimit, dtype=float)
    q_max = np.array(model.upperPositionLimit, dtype=float)
    v_max = np.array(model.velocityLimit, dtype=float)
    if not (np.all(np.isfinite(q_min)) and np.all(np.isfinite(q_max)) and np.all(q_min < q_max)):
        raise InvalidInput("URDF joint limits must be finite with lower < upper",
                           field="robot.urdf")
    if not np.all(v_max > 0):
        raise InvalidInput("URDF joint velocity limits must be positive", field="robot.urdf")
    a_max = np.asarray(spec.a_max, dtype=float) if spec.a_max is not None else default_a_max(v_max)
    j_max = np.asarray(spec.j_max, dtype=float) if spec.j_max is not None else default_j_max(a_max)
    for nm, arr in (("a_max", a_max), ("j_max", j_max)):
        if arr.shape != (model.nq,) or not np.all(arr > 0):
            raise InvalidInput(f"{nm}: expected {model.nq} positive values", field=f"robot.{nm}")
    # Dynamics only when every moving link carries an <inertial> with a positive mass
    # (pinocchio gives massless bodies otherwise); the URDF's effort limits are kept in
    # info (torque-limited timing then needs the cell's limits.tau_max).
    has_dyn = all(float(model.inertias[j].mass) > 0 for j in range(1, model.njoints))
    effort = np.array(model.effortLimit, dtype=float)
    prismatic = tuple(i for i, n in enumerate(movable)
                      if next(j for j in chain if j.get("name") == n).get("type") == "prismatic")
    return RobotModel(
        name=spec.name,
        model=model,
        flange_frame_id=fid,
        q_min=q_min,
        q_max=q_max,
        v_max=v_max,
        a_max=a_max,
        j_max=j_max,
        controller_sign=np.ones(model.nq),
        controller_offset=np.zeros(model.nq),
        ik_solver=None,
        ik_kind="numeric",
        prismatic=prismatic,
        capsules=chain_capsules(model, fid),
        info={"source": "URDF", "base_link": base, "tip_link": spec.tip_link,
              **({"inertia_source": "URDF <inertial>", "urdf_effort": effort.tolist()}
                 if has_dyn else {})},
        has_dynamics=has_dyn,
    )
