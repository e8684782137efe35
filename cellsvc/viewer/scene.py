"""The data a 3D viewer needs to show a planned program: a function of (cell, path, plan,
trajectory), JSON-ready, no files.

The robot is shipped as its kinematic chain (per joint: parent placement, axis, revolute or
prismatic), not as baked link poses: the browser evaluates FK at any scrub time from the
joint values, so a 1,000-pose plan costs kilobytes. The chain is read back from the
pinocchio model, so the browser's FK is the planner's FK (the browser tests compare them).
"""

from __future__ import annotations

import base64
from typing import Any

import numpy as np

from cellsvc.model import ManufacturingPath, ProcessSpec

MAX_SAMPLES = 2000  # trajectory samples shipped; the browser interpolates linearly between
MAX_MESH_FACES = 60_000  # above this the workpiece is decimated (by face sampling)
AXES = ("x", "y", "z", "rx", "ry", "rz")


def _r(a: Any, nd: int = 5) -> Any:
    x = np.round(np.asarray(a, dtype=float), nd)
    if np.all(np.isfinite(x)):
        return x.tolist()
    # JSON has no inf/NaN: non-finite values travel as null
    return np.where(np.isfinite(x), x, None).tolist()


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode()


def chain_data(robot: Any) -> dict[str, Any]:
    """Per moving joint: parent joint (-1 = base), 4x4 placement in the parent, unit axis and
    type ("R"/"P"), read off the pinocchio model by moving each joint alone."""
    import pinocchio as pin

    model = robot.model
    data = model.createData()
    joints = []
    q0 = np.zeros(model.nq)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.nq != 1:
            raise ValueError(f"joint {j} has {jm.nq} coordinates; the viewer handles 1-DoF joints")
        qa = q0.copy()
        qa[jm.idx_q] = 0.5
        pin.forwardKinematics(model, data, qa)
        parent = int(model.parents[j])
        base = (data.oMi[parent] * model.jointPlacements[j]) if parent > 0 \
            else model.jointPlacements[j]
        M = base.inverse() * data.oMi[j]  # the joint's own motion at 0.5
        w = pin.log3(M.rotation)
        if np.linalg.norm(w) > 1e-6:
            kind, axis = "R", w / np.linalg.norm(w)
        else:
            kind, axis = "P", M.translation / max(np.linalg.norm(M.translation), 1e-12)
        joints.append({"parent": parent - 1, "placement": _r(model.jointPlacements[j].homogeneous,
                                                             7),
                       "axis": _r(axis, 7), "type": kind, "q_index": int(jm.idx_q)})
    fr = model.frames[robot.flange_frame_id]
    return {"joints": joints, "flange_joint": int(fr.parentJoint) - 1,
            "flange_placement": _r(fr.placement.homogeneous, 7)}


def _shape(obj: Any) -> dict[str, Any] | None:
    s = obj.shape
    out: dict[str, Any] = {"name": obj.name, "pose": _r(obj.pose), "type": s.type}
    if s.type == "box":
        out["size"] = list(s.size)
    elif s.type == "sphere":
        out["radius"] = s.radius
    elif s.type == "cylinder":
        out.update(radius=s.radius, length=s.length)
    elif s.vertices is not None:
        out.update(vertices=_b64(np.asarray(s.vertices), "<f4"),
                   faces=_b64(np.asarray(s.faces), "<u4"))
    else:
        out["type"] = "unresolved_mesh"  # an artifact reference; drawn as a label only
    return out


def mesh_data(mesh: Any, max_faces: int = MAX_MESH_FACES) -> dict[str, Any]:
    V = np.asarray(mesh.vertices, dtype=float)
    F = np.asarray(mesh.faces, dtype=np.int64)
    decimated = False
    if len(F) > max_faces:
        # Keep an even subset of faces: enough to see the part, within the size budget.
        F = F[np.linspace(0, len(F) - 1, max_faces).astype(int)]
        used, F = np.unique(F, return_inverse=True)
        V, F = V[used], F.reshape(-1, 3)
        decimated = True
    return {"vertices": _b64(V, "<f4"), "faces": _b64(F, "<u4"), "n_faces": len(F),
            "decimated": decimated}


def tolerance_use(dev: np.ndarray, process: ProcessSpec, path: ManufacturingPath
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per pose and component, the used share of the tolerance window (0 centre/none used,
    1 at the band edge); exact and free components give 0. Returns (use (N, 6), max (N,))."""
    N = len(dev)
    use = np.zeros((N, 6))
    for si, seg in enumerate(path.segments):
        tol = process.for_segment(si)
        sl = slice(seg.start, min(seg.stop, N))
        for c, a in enumerate(AXES):
            t = tol.get(a)
            if t is None or t.mode != "window":
                continue
            d = dev[sl, c]
            hi = t.max if t.max > 0 else np.inf
            lo = -t.min if t.min < 0 else np.inf
            use[sl, c] = np.where(d >= 0, d / hi, -d / lo)
    return use, use.max(axis=1) if N else np.zeros(0)


def pose_measures(setup: Any, plan: Any) -> dict[str, Any]:
    """Per-pose measures to colour the path by: name -> {values, label, unit, good}, where
    ``good`` says which end of the scale is the safe one ("high"/"low"). ``setup``: the
    PlanningSetup the plan was made on (its path, process, robot and joint limits)."""
    from cellsvc.planning.solutions import joint_margin

    path, process, robot = setup.path, setup.process_or_default, setup.robot
    q_min, q_max = setup.q_min, setup.q_max
    out: dict[str, Any] = {}
    q = np.asarray(plan.q, dtype=float) if plan is not None else np.zeros((0, 0))
    n = len(path)
    if q.ndim == 2 and len(q) == n and n:
        out["joint_margin"] = {"values": _r(joint_margin(q, q_min, q_max), 4),
                               "label": "joint margin (1 = centred, 0 = at a limit)",
                               "unit": "", "good": "high", "range": [0.0, 1.0]}
        smin = np.array([robot.manipulability(x)[1] for x in q])
        out["singularity"] = {"values": _r(smin, 5),
                              "label": "distance to singularity (smallest singular value of J)",
                              "unit": "", "good": "high",
                              "range": [0.0, float(max(smin.max(), 1e-6))]}
    dev = getattr(plan, "deviations", None)
    if dev is not None and np.size(dev) and len(dev) == n:
        _, mx = tolerance_use(np.asarray(dev, dtype=float), process, path)
        out["tolerance_use"] = {"values": _r(mx, 4),
                                "label": "tolerance used (0 = none, 1 = at the band edge)",
                                "unit": "", "good": "low", "range": [0.0, 1.0]}
    cl = getattr(plan, "clearance", None)
    if cl is not None and np.size(cl) and len(cl) == n:
        c = np.asarray(cl, dtype=float).min(axis=1) * 1e3
        safety = process.collision.soft_activation_distance * 1e3
        out["clearance"] = {"values": _r(c, 2), "label": "clearance to obstacles",
                            "unit": "mm", "good": "high",
                            "range": [0.0, float(max(2 * safety, 1.0))],
                            "safety_mm": safety}
    return out


def _tcp_world(ck: Any, Q: np.ndarray) -> np.ndarray:
    """World positions of the TCP along Q (N, 3) by pinocchio FK."""
    H = ck.robot.fk_batch(Q)
    if ck.tool_on_flange:
        return (ck.H_W_B @ H @ ck.H_E_T)[:, :3, 3]
    return np.repeat(ck.H_W_T[None, :3, 3], len(Q), axis=0)


def scene_data(setup: Any, plan: Any = None, traj: Any = None, mesh: Any = None, *,
               max_samples: int = MAX_SAMPLES, title: str = "") -> dict[str, Any]:
    """Everything the viewer draws and plays, as a JSON-ready dict (SI units).

    ``setup``: the PlanningSetup of the plan (cell, path, process, robot with the effective
    limits, frame chain); ``plan``/``traj``: its PlanResult and TimedTrajectory, if any;
    ``mesh``: the workpiece (trimesh) in the workpiece frame P."""
    from cellsvc.kinematics.robot import Capsule

    cell, path = setup.cell, setup.path
    ck = setup.kin
    robot = setup.robot
    lo, hi = setup.q_min, setup.q_max
    caps: list[Capsule] = robot.collision_capsules
    scene: dict[str, Any] = {
        "version": 1, "title": title, "robot": robot.name, "dof": robot.dof,
        "mounting": "flange" if ck.tool_on_flange else "stationary", "base": _r(cell.base, 7),
        "chain": chain_data(robot),
        "capsules": [{"link": c.link, "p0": _r(c.p0), "p1": _r(c.p1), "radius": c.radius}
                     for c in caps],
        "q_min": _r(lo, 6), "q_max": _r(hi, 6), "v_max": _r(robot.v_max, 6),
        "tool": {"name": cell.tool.name, "tcp": _r(cell.tool.tcp, 7),
                 "shapes": [s for s in (_shape(o) for o in cell.tool.shapes) if s]},
        "workpiece_pose": _r(cell.workpiece_pose, 7),
        "obstacles": [s for s in (_shape(o) for o in cell.obstacles) if s],
        "controller": {"sign": _r(robot.controller_sign), "offset": _r(robot.controller_offset),
                       "prismatic": list(robot.prismatic)},
    }
    if mesh is not None:
        scene["workpiece"] = mesh_data(mesh)
    if path is not None:
        P = np.asarray(path.poses, dtype=float)
        k = max(1, len(P) // 40)
        scene["path"] = {
            "positions": _r(P[:, :3, 3], 6),
            "segments": [{"start": s.start, "stop": s.stop, "kind": s.kind, "name": s.name}
                         for s in path.segments],
            "frame_every": k,
            "frames": [{"index": i, "H": _r(P[i], 5)} for i in range(0, len(P), k)],
        }
        scene["measures"] = pose_measures(setup, plan)
    if plan is not None and plan.failure is not None:
        f = plan.failure
        scene["failure"] = {"pose_index": f.pose_index, "reason": f.reason,
                            "message": f.message, "constraint": f.constraint,
                            "value": f.value}
    home = np.asarray(cell.home if cell.home is not None else np.clip(np.zeros(robot.dof), lo, hi))
    if traj is not None and len(traj.t) > 0:
        n = min(max_samples, max(len(traj.t), 2))
        ts = np.linspace(traj.t[0], traj.t[-1], n)
        q, qd, _ = traj.evaluate(ts)
        # TCP speed from the Jacobian of the TCP relative to the part: what the process sees
        v = np.array([np.linalg.norm(ck.jacobian_tcp(a)[:3] @ b) for a, b in zip(q, qd,
                                                                                 strict=True)])
        knot_kind = np.empty(len(traj.t), dtype=object)
        knot_kind[:] = "air"
        for s in traj.segments:
            if s.kind == "process":
                knot_kind[s.start:s.stop + 1] = "process"
        idx = np.clip(np.searchsorted(traj.t, ts, side="right") - 1, 0, len(traj.t) - 1)
        kinds = [str(knot_kind[i]) for i in idx]
        scene["trajectory"] = {
            "t": _r(ts, 5), "q": _r(q, 6), "tcp_speed": _r(v, 5),
            "process": [1 if x == "process" else 0 for x in kinds],
            "tcp_world": _r(_tcp_world(ck, q), 5), "duration": float(traj.duration),
            "segments": [{"kind": s.kind, "t0": float(traj.t[s.start]),
                          "t1": float(traj.t[min(s.stop, len(traj.t) - 1)]), "name": s.name}
                         for s in traj.segments],
        }
        _clearance_data(scene["trajectory"], traj, ts)
    else:
        q_show = home
        if plan is not None and np.size(plan.q):
            fi = (plan.failure.pose_index if plan.failure is not None else None) or 0
            q_show = np.asarray(plan.q)[min(fi, len(plan.q) - 1)]
        scene["static_q"] = _r(q_show, 6)
    return scene


def _clearance_data(out: dict[str, Any], traj: Any, ts: np.ndarray) -> None:
    """Issue 22: the checked clearance (m) at the viewer's samples, interpolated between the
    verification's own samples, and per segment whether it is a planned detour."""
    rep = getattr(traj, "report", None) or {}
    view = (rep.get("clearance") or {}).get("viewer")
    if not view or not view.get("t"):
        return
    out["clearance_m"] = _r(np.interp(ts, view["t"], view["clearance_m"]), 5)
    detour = {m.get("segment"): not m.get("direct") for m in rep.get("free_moves", [])}
    for i, seg in enumerate(out["segments"]):
        if i in detour:
            seg["detour"] = bool(detour[i])
