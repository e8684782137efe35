"""Issue 27: contact drawing on a curved part -> Sunrise impedance program; KRL refused."""

from __future__ import annotations

import re
from functools import cache

import numpy as np
import pytest
import trimesh

from cellsvc.contact import plan_contact
from cellsvc.errors import InvalidInput
from cellsvc.kinematics.cell import CellKinematics
from cellsvc.model.cell import Cell, Tool, ToolLoad
from cellsvc.model.path import ManufacturingPath, Segment
from cellsvc.model.process import ProcessSpec
from cellsvc.timing import time_parametrize
from postprocessors import render_with_report
from tests.postprocessors.test_pp_sunrise import JAVAC, NO_JAVAC, _compile, _java6_violations

IIWA = "kuka_lbr_iiwa14_r820"
N_STROKE = 40  # poses per stroke
XDIR = np.array([-1.0, 0.0, 0.0])  # the pen's x: the flange x of an upright iiwa pointing down
R, ZC = 0.25, -0.22  # cylinder (axis along y) radius and centre height in P: a 3 cm bump


def bump_mesh(nx: int = 81, ny: int = 11) -> trimesh.Trimesh:
    x = np.linspace(-0.09, 0.09, nx)
    y = np.linspace(-0.05, 0.05, ny)
    X, Y = np.meshgrid(x, y, indexing="ij")
    Z = ZC + np.sqrt(R**2 - X**2)
    v = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    f = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            a, b, c, d = i * ny + j, (i + 1) * ny + j, (i + 1) * ny + j + 1, i * ny + j + 1
            f += [[a, b, c], [a, c, d]]
    return trimesh.Trimesh(v, np.asarray(f), process=False)


def _frame(p: np.ndarray, n: np.ndarray, xdir: np.ndarray) -> np.ndarray:
    z = -n / np.linalg.norm(n)
    x = xdir - z * (xdir @ z)
    x /= np.linalg.norm(x)
    H = np.eye(4)
    H[:3, 0], H[:3, 1], H[:3, 2], H[:3, 3] = x, np.cross(z, x), z, p
    return H


def stroke_path() -> ManufacturingPath:
    """Two strokes across the bump (y = -/+ 2 cm), each approached and left along the
    normal by 3 cm."""
    poses, segs = [], []
    for y in (-0.02, 0.02):
        xs = np.linspace(-0.06, 0.06, N_STROKE)
        surf = [np.array([x, y, ZC + np.sqrt(R**2 - x**2)]) for x in xs]
        nrm = [np.array([x, 0.0, p[2] - ZC]) / R for x, p in zip(xs, surf, strict=True)]
        stroke = [_frame(p, n, XDIR) for p, n in zip(surf, nrm, strict=True)]
        app = [_frame(surf[0] + d * nrm[0], nrm[0], XDIR)
               for d in np.linspace(0.03, 0.0, 6)[:-1]]
        ret = [_frame(surf[-1] + d * nrm[-1], nrm[-1], XDIR)
               for d in np.linspace(0.0, 0.03, 6)[1:]]
        if poses:  # a planned transition in the air between the strokes
            from scipy.spatial.transform import Rotation, Slerp

            a, b = poses[-1], app[0]
            tr = []
            us = np.linspace(0.0, 1.0, 14)[1:-1]
            rots = Slerp([0.0, 1.0], Rotation.from_matrix([a[:3, :3], b[:3, :3]]))(us)
            for u, rm in zip(us, rots.as_matrix(), strict=True):
                H = a.copy()
                H[:3, :3] = rm
                H[:3, 3] = (1 - u) * a[:3, 3] + u * b[:3, 3] + [0.0, 0.0, 0.02 * np.sin(
                    np.pi * u)]
                tr.append(H)
            segs.append(Segment(start=len(poses), stop=len(poses) + len(tr),
                                kind="transition"))
            poses += tr
        k = len(poses)
        segs += [Segment(start=k, stop=k + 5, kind="approach"),
                 Segment(start=k + 5, stop=k + 5 + N_STROKE, kind="process"),
                 Segment(start=k + 5 + N_STROKE, stop=k + 10 + N_STROKE, kind="retract")]
        poses += app + stroke + ret
    return ManufacturingPath(poses=np.asarray(poses), segments=segs)


def pen_cell() -> Cell:
    wp = np.eye(4)
    wp[:3, 3] = [0.55, 0.0, 0.22]
    tcp = np.eye(4)
    tcp[2, 3] = 0.15
    return Cell(robot=IIWA, workpiece_pose=wp,
                tool=Tool(name="pen", tcp=tcp, load=ToolLoad(mass=0.3, com=(0, 0, 0.07))))


def joint_path(kin: CellKinematics, path: ManufacturingPath) -> np.ndarray:
    sols = kin.ik_path(path.poses, psi_step=np.radians(5.0))
    prev = np.array([0.0, 0.5, 0.0, -1.6, 0.0, 1.05, 0.0])  # elbow up, pen down over P
    out = []
    for s in sols:
        assert len(s), "pose unreachable"
        prev = s[np.argmin(np.max(np.abs(s - prev), axis=1))]
        out.append(prev)
    return np.asarray(out)


@cache
def scenario():
    cell, path = pen_cell(), stroke_path()
    kin = CellKinematics(cell)
    q = joint_path(kin, path)
    traj = time_parametrize(q, cell=cell, path=path)
    proc = ProcessSpec.preset("contact_drawing")
    plan = plan_contact(kin, traj, proc, mesh=bump_mesh())
    return cell, path, kin, traj, proc, plan


def test_predicted_force_within_10_percent_and_misplacement_reported() -> None:
    _, _, kin, traj, proc, plan = scenario()
    f_d = proc.contact.force_n
    assert len(plan.strokes) == 2
    for st in plan.strokes:
        assert len(st.force_n) > 60  # knots and interval middles of the commanded spline
        assert np.all(np.abs(st.force_n - f_d) <= 0.10 * f_d)
        # +-1 mm along the normal changes the force by k_z * 1 mm = 0.5 N (tool ~ normal)
        assert np.allclose(st.force_plus_n - st.force_n, 0.5, atol=0.05)
        assert np.allclose(st.force_n - st.force_minus_n, 0.5, atol=0.05)
        assert np.allclose(st.offset_m, f_d / 500.0, rtol=0.02)
    rep = plan.report
    assert rep["held_within_10pct"] and rep["surface"] == "mesh"
    assert rep["contact_lost_if_part_away"] == []  # 6 mm of spring travel > 1 mm
    # the commanded TCP really is d0 inside the part (independent FK + mesh distance)
    st = plan.strokes[0]
    H = kin.tcp_in_workpiece_batch(plan.trajectory.q[st.k0:st.k1 + 1])
    _, dist, _ = trimesh.proximity.closest_point(bump_mesh(), H[:, :3, 3])
    assert np.allclose(dist, 0.006, atol=3e-4)
    # outside the strokes the commanded path is the planned one
    assert np.array_equal(plan.trajectory.q[:st.k0], traj.q[:st.k0])


def test_contact_lost_where_the_part_is_far_away() -> None:
    _, _, kin, traj, proc, _ = scenario()
    soft = proc.model_copy(update={"contact": proc.contact.model_copy(
        update={"misplacement_m": 0.008})})
    plan = plan_contact(kin, traj, soft, mesh=bump_mesh())
    assert plan.report["contact_lost_if_part_away"] == [s.segment for s in plan.strokes]
    lost = plan.report["strokes"][0]["minus"]["lost_at_s_m"]
    assert lost and lost[0][0] == 0.0  # the whole stroke: 8 mm > 6 mm of spring travel


@pytest.fixture(scope="module")
def compiled_contact(tmp_path_factory):
    if JAVAC is None:
        pytest.skip(NO_JAVAC)
    cell, _, _, traj, _, plan = scenario()
    files, rep = render_with_report("kuka_sunrise", traj, cell=cell, name="DRAW_1",
                                    contact=plan, package="application.contact")
    classes = _compile(files, tmp_path_factory.mktemp("contact"))
    return files, rep, classes


def test_sunrise_contact_program_compiles_with_approach_contact_lift(compiled_contact) -> None:
    files, rep, classes = compiled_contact
    java = next(v for k, v in files.items() if k.endswith(".java"))
    assert _java6_violations(java) == []
    assert (classes / "application/contact/DRAW_1.class").exists()
    modes = [b["mode"] for b in rep["contact"]["blocks"]]
    # per stroke: approach (position, force break), contact (impedance), lift (position)
    i = [k for k, m in enumerate(modes) if m == "contact"]
    assert len(i) == 2
    for k in i:
        assert modes[k - 1] == "approach" and modes[k + 1] == "lift"
    calls = re.findall(r"runBlock\(join\([^)]*\)\), (\w+), \"([^\"]+)\"\);", java)
    assert [c[0] for c in calls].count("CONTACT") == 2
    assert ("APPROACH", "stroke 1") in calls and ("LIFT", "stroke 2") in calls
    assert "contactMode.parametrize(CartDOF.Z).setStiffness(500.0)" in java
    assert ".setAdditionalControlForce(0.000);" in java
    assert "ForceCondition.createNormalForceCondition(tool.getDefaultMotionFrame(), " \
           "CoordinateAxis.Z, 1.500);" in java
    assert "tool.move(batch.setMode(contactMode).breakWhen(overForce))" in java
    assert "linRel(0.0, 0.0, SEARCH_MM" in java
    assert "LoadData load = new LoadData();" in java  # the pen's load
    assert rep["contact"]["held_within_10pct"]


def test_krl_target_refused_naming_force_torque_control() -> None:
    cell, _, _, traj, _, plan = scenario()
    with pytest.raises(InvalidInput) as ei:
        render_with_report("kuka_krl", traj, cell=cell, contact=plan)
    assert "KUKA.ForceTorqueControl" in str(ei.value) and ei.value.field == "target"


def test_contact_spec_validation() -> None:
    p = ProcessSpec.preset("polishing")
    assert p.kind == "contact" and p.contact.force_n > ProcessSpec.preset(
        "contact_drawing").contact.force_n
    with pytest.raises(ValueError, match="needs contact"):
        ProcessSpec(kind="contact")
    with pytest.raises(ValueError, match="force_limit_n"):
        ProcessSpec(kind="contact", contact={"force_n": 10.0, "force_limit_n": 5.0})
    with pytest.raises(ValueError):
        ProcessSpec(kind="contact", contact={"force_n": 3.0, "stiffness_z": 9000.0})
    with pytest.raises(InvalidInput, match="contact process"):
        _, _, kin, traj, _, _ = scenario()
        plan_contact(kin, traj, ProcessSpec.preset("drawing"), mesh=bump_mesh())


def test_pipeline_refuses_krl_for_a_contact_process_before_any_work() -> None:
    from cellsvc.pipeline import PipelineSpec

    with pytest.raises(InvalidInput) as ei:
        PipelineSpec(cell=pen_cell(), path=stroke_path(), process="contact_drawing",
                     targets=["kuka_sunrise", "kuka_krl"])
    assert "KUKA.ForceTorqueControl" in str(ei.value) and ei.value.field == "targets"


def test_pipeline_contact_drawing_to_sunrise() -> None:
    """The job: plan -> time (torque-limited on the iiwa) -> contact plan on the path's
    tangent planes (no mesh given) -> Sunrise impedance program and the force figure."""
    from cellsvc.pipeline import PipelineSpec, run_pipeline

    spec = PipelineSpec(cell=pen_cell(), path=stroke_path(), process="contact_drawing",
                        targets=["kuka_sunrise"], planner="fast", feasibility_map=False)
    out = run_pipeline(spec)
    assert out.ok, out.summary.get("failure")
    c = out.summary["contact"]
    assert c["surface"] == "path tangent planes" and c["held_within_10pct"]
    assert abs(c["predicted_min_n"] - 3.0) <= 0.3 and abs(c["predicted_max_n"] - 3.0) <= 0.3
    java = next(v.decode() for k, v in out.files.items() if k.endswith(".java"))
    assert java.count("CONTACT, \"stroke") == 2
    html = out.files["PART_1_report.html"].decode()
    assert "Predicted contact force along the strokes" in html
    assert "Joint torque against its limit" in html
    assert out.trajectory.report["torque"]["peak_use"]
