"""Validation scenarios of the optimal planner (thesis 5.5): drawing (Tab. 5.1, iiwa) and
spraying (Tab. 5.2, KR8), an infeasible path, determinism across process counts.

Results are checked independently of the planner: deviations by plain FK through
CellKinematics, collisions with python-fcl (not coal) at a fine joint interpolation.
"""

from __future__ import annotations

import fcl
import numpy as np
import pytest

from cellsvc.errors import InvalidInput
from cellsvc.kinematics import CellKinematics
from cellsvc.model import ManufacturingPath
from cellsvc.model.cell import Box, CollisionObject, Cylinder, MeshShape
from cellsvc.planning.optimal import plan_optimal
from cellsvc.scenarios.drawing import drawing_scenario
from cellsvc.scenarios.spraying import spraying_scenario
from cellsvc.transforms import inv, make_transform, matrix_to_rpy

DEG = np.pi / 180
TOL = 1e-6


def _fk_deviations(ck: CellKinematics, Q: np.ndarray, H_P_M: np.ndarray) -> np.ndarray:
    out = []
    for q, M in zip(Q, H_P_M, strict=True):
        H_M_T = inv(M) @ ck.tcp_in_workpiece(q)
        out.append(np.r_[H_M_T[:3, 3], matrix_to_rpy(H_M_T[:3, :3])])
    return np.asarray(out)


def _fcl_geom(shape: object) -> fcl.CollisionGeometry:
    if isinstance(shape, Box):
        return fcl.Box(*shape.size)
    if isinstance(shape, Cylinder):
        return fcl.Cylinder(shape.radius, shape.length)
    assert isinstance(shape, MeshShape)
    m = fcl.BVHModel()
    v = np.asarray(shape.vertices, float)
    f = np.asarray(shape.faces, int)
    m.beginModel(len(v), len(f))
    m.addSubModel(v, f)
    m.endModel()
    return m


def _obj(geom: fcl.CollisionGeometry, H: np.ndarray) -> fcl.CollisionObject:
    return fcl.CollisionObject(geom, fcl.Transform(H[:3, :3], H[:3, 3]))


def _capsule_pose(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, float]:
    a = p1 - p0
    L = float(np.linalg.norm(a))
    z = a / L
    x = np.cross([1.0, 0, 0] if abs(z[0]) < 0.9 else [0, 1.0, 0], z)
    x /= np.linalg.norm(x)
    return make_transform(np.column_stack((x, np.cross(z, x), z)), 0.5 * (p0 + p1)), L


def _collisions_fcl(scn, Q: np.ndarray, step: float, robot_vs: bool = True,
                    workpiece: list | None = None) -> list[int]:
    """Indices k where pose k or the joint-space segment k -> k+1 collides (python-fcl)."""
    cell = scn.cell
    ck = CellKinematics(cell)
    r = ck.robot
    H_B_W = inv(cell.base)
    statics = [_obj(_fcl_geom(o.shape), H_B_W @ o.pose) for o in cell.obstacles]
    if cell.mounting == "stationary":
        statics += [_obj(_fcl_geom(s.shape), H_B_W @ s.pose) for s in cell.tool.shapes]
    hits = []
    for k in range(len(Q)):
        nxt = Q[k + 1] if k + 1 < len(Q) else Q[k]
        m = max(1, int(np.ceil(np.max(np.abs(nxt - Q[k])) / step)))
        for s in range(m):
            q = Q[k] + (nxt - Q[k]) * (s / m)
            movers = []
            if robot_vs:
                F = r.joint_frames(q)
                for c in r.collision_capsules:
                    Hc, L = _capsule_pose(c.p0, c.p1)
                    movers.append(_obj(fcl.Capsule(c.radius, L), F[c.link] @ Hc))
            H_B_E = r.fk(q)
            if cell.mounting == "flange":
                movers += [_obj(_fcl_geom(t.shape), H_B_E @ t.pose) for t in cell.tool.shapes]
            for w in workpiece or []:
                movers.append(_obj(_fcl_geom(w.shape), H_B_E @ cell.workpiece_pose @ w.pose))
            if any(fcl.collide(a, b, fcl.CollisionRequest(), fcl.CollisionResult())
                   for a in movers for b in statics):
                hits.append(k)
                break
    return hits


# --------------------------------------------------------------------------- drawing
@pytest.fixture(scope="module")
def drawing():
    scn = drawing_scenario(n_poses=150)
    # the optimal stage's own plan at the poses (the plan contract of cellsvc.planning.plan
    # is tested in test_plan_contract.py)
    res = plan_optimal(scn.cell, scn.path, scn.process, max_starts=3, **scn.options)
    return scn, res


def test_drawing_has_exactly_unreachable_poses(drawing) -> None:
    scn, _ = drawing
    ck = CellKinematics(scn.cell)
    sols = ck.robot.ik_batch(ck.flange_targets(scn.path.poses))
    share = np.mean([len(s) == 0 for s in sols])
    assert share > 0.15, share


def test_drawing_complete_path_inside_bands(drawing) -> None:
    scn, res = drawing
    assert res.ok, res.failure
    assert res.planner == "optimal"
    N = len(scn.path)
    assert res.q.shape == (N, 7)
    ck = CellKinematics(scn.cell)
    dev = _fk_deviations(ck, res.q, scn.path.poses)
    assert np.max(np.abs(dev[:, :3])) < TOL                            # position exact
    lim = np.array([40, 40, 20]) * DEG
    assert np.all(np.abs(dev[:, 3:]) <= lim + TOL)                     # (5.40b)
    assert np.max(np.abs(dev[:, 3:5])) > 5 * DEG                       # tolerances used
    np.testing.assert_allclose(res.deviations, dev, atol=1e-9)
    r = ck.robot
    assert np.all(res.q >= r.q_min - 1e-12) and np.all(res.q <= r.q_max + 1e-12)
    assert np.max(np.abs(np.diff(res.q, axis=0))) <= 0.5 + 1e-9
    assert res.clearance.shape == (N, len(res.obstacle_names))
    assert set(res.obstacle_names) == {"table", "box"}
    assert len(res.starts) >= 1 and all("reached" in s and "q0" in s for s in res.starts)
    assert len(res.report["solve_ms"]) == N
    assert len(res.report["sigma_min"]) == N and len(res.report["joint_margin"]) == N


def test_drawing_collision_free_by_independent_check(drawing) -> None:
    scn, res = drawing
    assert res.ok
    assert _collisions_fcl(scn, res.q, step=0.01) == []
    assert np.min(res.clearance) > 0.0


# -------------------------------------------------------------------------- spraying
@pytest.fixture(scope="module")
def spraying():
    scn = spraying_scenario(n_poses=120)
    res = plan_optimal(scn.cell, scn.path, scn.process, max_starts=2, **scn.options)
    return scn, res


def test_spraying_bands_and_free_spin(spraying) -> None:
    scn, res = spraying
    assert res.ok, res.failure
    ck = CellKinematics(scn.cell)
    dev = _fk_deviations(ck, res.q, scn.path.poses)
    assert np.max(np.abs(dev[:, :2])) < TOL                            # x, y exact
    assert np.all(dev[:, 2] >= -0.055 - TOL) and np.all(dev[:, 2] <= 0.045 + TOL)
    # rx, ry exact: the spray axis z_T coincides with z_M.
    for q, M in zip(res.q, scn.path.poses, strict=True):
        zT = ck.tcp_in_workpiece(q)[:3, 2]
        assert np.arccos(min(1.0, float(zT @ M[:3, 2]))) < TOL
    assert np.max(np.abs(dev[:, 5])) > 60 * DEG                        # free spin used


def test_spraying_no_collision_workpiece_vs_nozzle(spraying) -> None:
    scn, res = spraying
    assert res.ok
    assert set(res.obstacle_names) >= {"nozzle", "machine"}
    assert _collisions_fcl(scn, res.q, step=0.01, robot_vs=True,
                           workpiece=scn.options["workpiece_shapes"]) == []


# ------------------------------------------------------------------------ infeasible
def test_path_out_of_reach_fails_with_precise_reason() -> None:
    scn = drawing_scenario(n_poses=40)
    # A straight line pointing down, leaving the iiwa's reach (~1.2 m) along x.
    N = 40
    H = np.tile(np.eye(4), (N, 1, 1))
    H[:, :3, :3] = np.diag([1.0, -1.0, -1.0])
    H[:, 0, 3] = np.linspace(0.0, 0.9, N)         # P is 0.66 m in front of the robot
    H[:, 2, 3] = 0.2
    path = ManufacturingPath.from_poses(H)
    ck = CellKinematics(scn.cell)
    exact = [len(s) > 0 for s in ck.robot.ik_batch(ck.flange_targets(H))]
    first_bad = exact.index(False)
    res = plan_optimal(scn.cell, path, scn.process, max_starts=2, **scn.options)
    assert not res.ok
    f = res.failure
    assert f is not None and f.pose_index is not None
    assert f.pose_index >= first_bad          # tolerances extend the reach, never shrink it
    assert f.reason in ("tolerance", "continuity")
    if f.reason == "tolerance":
        assert "position" in f.constraint and "(5.13)" in f.constraint
    assert f.value is not None and f.value > 1e-6
    assert all(s["reached"] <= f.pose_index + 1 for s in res.starts)


def test_bad_options_are_invalid_input() -> None:
    scn = drawing_scenario(n_poses=10)
    with pytest.raises(InvalidInput) as e:
        plan_optimal(scn.cell, scn.path, scn.process, max_startz=3)
    assert e.value.field == "max_startz"
    with pytest.raises(InvalidInput) as e:
        plan_optimal(scn.cell, scn.path, None)
    assert e.value.field == "process"
    with pytest.raises(InvalidInput) as e:
        plan_optimal(scn.cell, scn.path, scn.process, workers=0)
    assert e.value.field == "workers"
    with pytest.raises(InvalidInput) as e:
        plan_optimal(scn.cell, scn.path, scn.process, starts=[[0.1, 0.2, 0.3]])
    assert e.value.field == "starts"
    with pytest.raises(InvalidInput) as e:
        plan_optimal(scn.cell, scn.path, "no-such-process")
    assert e.value.field == "process"


# ----------------------------------------------------------------------- determinism
def test_result_does_not_depend_on_worker_count() -> None:
    scn = spraying_scenario(n_poses=30)
    a = plan_optimal(scn.cell, scn.path, scn.process, max_starts=2, workers=1,
                     **scn.options)
    b = plan_optimal(scn.cell, scn.path, scn.process, max_starts=2, workers=2,
                     **scn.options)
    assert a.ok and b.ok
    assert np.array_equal(a.q, b.q)
    assert a.report["best_start"] == b.report["best_start"]
    assert [s["cost"] for s in a.starts] == [s["cost"] for s in b.starts]
    assert [s["reached"] for s in a.starts] == [s["reached"] for s in b.starts]


def test_blocked_path_fails_with_collision_reason() -> None:
    scn = drawing_scenario(n_poses=40, rows=2)
    # A box sitting on the workpiece across the middle of every row: the marker cannot
    # reach the surface under it, whatever the tilt.
    H_W_P = scn.cell.workpiece_pose
    block = CollisionObject(name="block", shape=Box(size=(0.04, 0.5, 0.25)),
                            pose=H_W_P @ make_transform(p=[0.0, 0.0, 0.12]))
    cell = scn.cell.model_copy(update={"obstacles": [*scn.cell.obstacles, block]})
    res = plan_optimal(cell, scn.path, scn.process, max_starts=1, **scn.options)
    assert not res.ok
    f = res.failure
    assert f.reason == "collision", f
    assert "block" in f.constraint and "(5.29)" in f.constraint
    # It fails where the row reaches the block (x of the path close to the block).
    x_fail = scn.path.poses[f.pose_index, 0, 3]
    assert abs(x_fail) < 0.08
    assert f.value > 0
