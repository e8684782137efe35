"""Issue 27: dynamics (inertias, tool load, RNEA) and torque-limited timing."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from cellsvc.dynamics import dynamics_model, joint_torques
from cellsvc.errors import Infeasible, InvalidInput
from cellsvc.kinematics import robot_model
from cellsvc.model.cell import Cell, Tool, ToolLoad
from cellsvc.timing import time_parametrize
from cellsvc.timing.torque import hermite_samples
from cellsvc.timing.trajectory import TimedTrajectory

IIWA = "kuka_lbr_iiwa14_r820"
TAU = np.array([320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0])
# "velocity-only": the acceleration limit far above what the torques allow
FAST = {"a_max": [40.0] * 7}
LOAD5 = ToolLoad(mass=5.0, com=(0.0, 0.0, 0.3))


def outstretched_path(n: int = 200) -> np.ndarray:
    """Arm near horizontal (A2 57..86 deg, A4 small): the largest gravity and inertia."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    qa = np.array([-0.8, 1.0, 0.0, -0.2, 0.0, 0.3, 0.0])
    qb = np.array([0.8, 1.5, 0.0, -0.5, 0.0, 0.9, 0.0])
    return qa + (qb - qa) * s


def test_iiwa_has_inertias_and_published_torque_limits() -> None:
    r = robot_model(IIWA)
    assert r.has_dynamics and np.allclose(r.tau_max, TAU)
    masses = [r.model.inertias[j].mass for j in range(1, r.model.njoints)]
    assert sum(masses) == pytest.approx(25.61, abs=0.01)
    assert "Drake" in r.info["inertia_source"]
    assert not robot_model("kuka_kr8_r1620").has_dynamics


def test_gravity_torque_matches_hand_statics_and_tool_load() -> None:
    """A2 horizontal, arm straight: the load adds m g (lever from A2 to the load's CoM)."""
    q = np.zeros(7)
    q[1] = np.pi / 2
    z = np.zeros(7)
    bare = joint_torques(Cell(robot=IIWA), q, z, z)
    loaded = joint_torques(Cell(robot=IIWA, tool=Tool(load=LOAD5)), q, z, z)
    lever_a2 = 1.306 - 0.36 + 0.3  # flange 1.306 m above the base, A2 at 0.36 m
    lever_a6 = 1.306 - 1.18 + 0.3
    assert abs(loaded[1] - bare[1]) == pytest.approx(5 * 9.81 * lever_a2, rel=1e-6)
    assert abs(loaded[5] - bare[5]) == pytest.approx(5 * 9.81 * lever_a6, rel=1e-6)
    # upright: no gravity torque about the vertical A1 or at the straight joints
    up = joint_torques(Cell(robot=IIWA, tool=Tool(load=LOAD5)), z, z, z)
    assert np.max(np.abs(up)) < 1.0


def test_rnea_batched_equals_pinocchio_and_base_tilt_turns_gravity() -> None:
    rng = np.random.default_rng(3)
    Q, QD, QDD = (rng.uniform(-1, 1, (20, 7)) for _ in range(3))
    cell = Cell(robot=IIWA, tool=Tool(load=ToolLoad(mass=2.0, com=(0.01, 0.0, 0.1),
                                                    inertia=(0.01, 0.01, 0.02))))
    dyn = dynamics_model(cell)
    tau = joint_torques(dyn, Q, QD, QDD)
    data = dyn.model.createData()
    for i in (0, 7, 19):
        assert np.allclose(tau[i], pin.rnea(dyn.model, data, Q[i], QD[i], QDD[i]))
    # a ceiling-mounted base (turned by pi about x): gravity along +z of the base
    base = np.diag([1.0, -1.0, -1.0, 1.0])
    flipped = joint_torques(Cell(robot=IIWA, base=base), Q[:1] * 0 + [[0, 1.2, 0, 0, 0, 0, 0]],
                            np.zeros((1, 7)), np.zeros((1, 7)))
    upright = joint_torques(Cell(robot=IIWA), [[0, 1.2, 0, 0, 0, 0, 0]], np.zeros((1, 7)),
                            np.zeros((1, 7)))
    assert flipped[0, 1] == pytest.approx(-upright[0, 1], rel=1e-9)


def test_hermite_samples_match_the_trajectory_evaluation() -> None:
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.01, 0.05, 30))
    q = rng.normal(size=(30, 7))
    qd = rng.normal(size=(30, 7))
    ts, Q, QD, QDD = hermite_samples(t, q, qd)
    tr = TimedTrajectory(t, q, qd, np.zeros_like(q))
    mid = (ts > t[0]) & (ts < t[-1])
    inner = mid & ~np.isin(ts, t)  # interval middles: no one-sided ambiguity
    q2, qd2, qdd2 = tr.evaluate(ts[inner])
    assert np.allclose(Q[inner], q2) and np.allclose(QD[inner], qd2)
    assert np.allclose(QDD[inner], qdd2)


def test_heavy_tool_outstretched_velocity_only_overloads_torque_limited_does_not() -> None:
    Q = outstretched_path()
    cell = Cell(robot=IIWA, tool=Tool(load=LOAD5), limits=FAST)
    fast = time_parametrize(Q, cell=cell, torque_limited=False)
    assert "torque" not in fast.report
    tau = joint_torques(cell, fast.q, fast.qd, fast.qdd)
    assert np.max(np.abs(tau) / TAU) > 1.1  # RNEA shows the overload
    slow = time_parametrize(Q, cell=cell)  # default on for the iiwa
    rep = slow.report["torque"]
    assert max(rep["peak_use"]) <= 1.01
    assert slow.duration > fast.duration
    # independent check on a fine sampling of what the controller follows
    ts = np.linspace(0.0, slow.duration, 3001)
    q, qd, qdd = slow.evaluate(ts)
    assert np.max(np.abs(joint_torques(cell, q, qd, qdd)) / TAU) <= 1.01
    assert rep["binding_joints"]  # it says where the torque binds
    assert any("joint torque limits bind" in w for w in slow.report["warnings"])
    assert rep["verify_s_per_motion_s"] > 0


def test_no_tool_torque_limited_cycle_equals_velocity_only() -> None:
    Q = outstretched_path()
    cell = Cell(robot=IIWA, limits=FAST)
    a = time_parametrize(Q, cell=cell, torque_limited=False)
    b = time_parametrize(Q, cell=cell)
    assert b.duration == pytest.approx(a.duration, rel=0.02)
    assert max(b.report["torque"]["peak_use"]) < 1.0


def test_ruckig_free_move_slowed_for_torque_and_says_so() -> None:
    Q = outstretched_path(50)
    home = np.array([-2.0, 0.6, 0.0, -0.3, 0.0, 0.2, 0.0])
    cell = Cell(robot=IIWA, tool=Tool(load=LOAD5), limits={"a_max": [40.0] * 7,
                                                             "j_max": [2000.0] * 7}, home=home)
    tr = time_parametrize(Q, cell=cell)
    rep = tr.report["torque"]
    assert rep["slowed_moves"] and rep["slowed_moves"][0]["time_scale"] > 1.0
    assert any("slowed down" in w for w in tr.report["warnings"])
    ts = np.linspace(0.0, tr.duration, 4001)
    q, qd, qdd = tr.evaluate(ts)
    assert np.max(np.abs(joint_torques(cell, q, qd, qdd)) / TAU) <= 1.01


def test_torque_limits_off_and_validation() -> None:
    Q = outstretched_path(50)
    off = time_parametrize(Q, cell=Cell(robot=IIWA, limits={"tau_max": "off"}))
    assert "torque" not in off.report
    with pytest.raises(InvalidInput) as ei:
        Cell(robot="kuka_kr8_r1620", limits={"tau_max": [100.0] * 6})
    assert ei.value.field == "limits.tau_max"
    with pytest.raises(InvalidInput) as ei:
        Cell(robot=IIWA, limits={"tau_max": [100.0] * 6})
    assert ei.value.field == "limits.tau_max"
    with pytest.raises(InvalidInput):
        time_parametrize(np.zeros((5, 6)) + 0.1, cell=Cell(robot="kuka_kr8_r1620"),
                         torque_limited=True)


def test_static_overload_is_infeasible_with_the_axis() -> None:
    Q = outstretched_path(50)
    cell = Cell(robot=IIWA, tool=Tool(load=ToolLoad(mass=60.0, com=(0.0, 0.0, 0.3))))
    with pytest.raises(Infeasible) as ei:
        time_parametrize(Q, cell=cell)
    assert "static torque" in str(ei.value) and ei.value.details["axis"].startswith("A")


def test_report_plots_torque_use_against_the_limit() -> None:
    from cellsvc.planning.result import PlanResult
    from cellsvc.reports.html import figures

    Q = outstretched_path(60)
    cell = Cell(robot=IIWA, tool=Tool(load=LOAD5), limits=FAST)
    tr = time_parametrize(Q, cell=cell)
    plan = PlanResult(ok=True, planner="test", q=Q)
    figs = figures(plan, tr, path=None, process=None, q_min=None, q_max=None, v_max=None,
                   a_max=None)
    titles = [f[0] for f in figs]
    assert "Joint torque against its limit" in titles
    png = dict((f[0], f[1]) for f in figs)["Joint torque against its limit"]
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
