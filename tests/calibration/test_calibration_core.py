"""Measured TCP, BASE and part pose: simulate the measurements of a known truth with noise
and recover it (issue 28's accuracy bounds); degenerate measurements are reported."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from cellsvc.calibration import (
    base_3point,
    base_least_squares,
    register_part,
    tcp_4point,
    tcp_abc_2point,
)
from cellsvc.calibration.registration import suggest_touch_points
from cellsvc.errors import InvalidInput
from cellsvc.geometry import generate
from cellsvc.transforms import inv, make_transform

NOISE = 0.05e-3  # m, standard deviation per axis of every measured position
SEEDS = range(8)


def _rand_rot(rng: np.random.Generator, scale: float) -> np.ndarray:
    return Rotation.from_rotvec(rng.normal(size=3) * scale).as_matrix()


def _angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(R).magnitude()))


def _touch_poses(rng: np.random.Generator, H_E_T: np.ndarray, tip_B: np.ndarray,
                 R_list: list[np.ndarray], local: np.ndarray | None = None) -> np.ndarray:
    """Flange poses that bring the tool point ``local`` (default the TCP) to ``tip_B``,
    with the robot's positioning noise on the flange position."""
    p_T = H_E_T[:3, 3] if local is None else local
    out = []
    for R in R_list:
        out.append(make_transform(R, tip_B - R @ p_T + rng.normal(size=3) * NOISE))
    return np.array(out)


@pytest.mark.parametrize("seed", SEEDS)
def test_tcp_4point_recovers_the_tcp_within_0_1_mm(seed: int) -> None:
    rng = np.random.default_rng(seed)
    H_E_T = make_transform(_rand_rot(rng, 0.5), rng.uniform(-0.05, 0.05, 3) + np.array([0, 0, 0.2]))
    tip = np.array([0.9, 0.1, 0.3])
    base_R = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    # 8 orientations up to 45 deg apart: at 0.05 mm noise per axis the error stays below
    # 0.1 mm in 500 of 500 random trials (4 poses: 76 %, 6 poses: 99.6 %; bench figures
    # in the README)
    R_list = [base_R @ Rotation.from_euler("xyz", a, degrees=True).as_matrix()
              for a in ([0, 0, 0], [45, 0, 0], [0, 45, 0], [-45, -30, 60], [30, -45, -90],
                        [-40, 40, 120], [45, 20, -150], [-20, -45, 180])]
    res = tcp_4point(_touch_poses(rng, H_E_T, tip, R_list))
    assert np.linalg.norm(res.H[:3, 3] - H_E_T[:3, 3]) < 0.1e-3
    assert np.linalg.norm(np.asarray(res.extra["point_B"]) - tip) < 0.1e-3
    assert res.verdict.ok and not res.conditioning.degenerate
    assert res.residuals.shape == (8,) and res.residuals.max() < 0.3e-3


def test_tcp_4point_names_the_bad_pose_and_the_degenerate_set() -> None:
    rng = np.random.default_rng(0)
    H_E_T = make_transform(None, [0.0, 0.0, 0.2])
    R_list = [Rotation.from_euler("xyz", a, degrees=True).as_matrix()
              for a in ([0, 0, 0], [30, 0, 0], [0, 30, 0], [-30, -20, 30], [20, -25, -40])]
    H = _touch_poses(rng, H_E_T, np.array([0.8, 0, 0.4]), R_list)
    H[3, :3, 3] += [0.0, 2e-3, 0.0]          # the operator slipped on pose 4
    res = tcp_4point(H)
    assert not res.verdict.ok and res.verdict.worst == 3
    assert "row 4" in res.verdict.message
    same = np.array([H[0]] * 4)               # four times the same orientation
    deg = tcp_4point(same)
    assert deg.conditioning.degenerate and not deg.verdict.ok
    with pytest.raises(InvalidInput) as e:
        tcp_4point(H[:3])
    assert e.value.field == "poses"


def test_tcp_abc_2point_recovers_the_tool_orientation() -> None:
    rng = np.random.default_rng(3)
    R_true = _rand_rot(rng, 0.6)
    H_E_T = make_transform(R_true, [0.01, -0.02, 0.2])
    tip = np.array([0.8, 0.0, 0.3])
    lever = 0.1
    behind = H_E_T[:3, 3] - lever * R_true[:, 0]            # on the tool's -X axis
    side = H_E_T[:3, 3] + lever * R_true[:, 1] + 0.02 * R_true[:, 0]   # XY plane, +Y
    R0 = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    H = np.array([_touch_poses(rng, H_E_T, tip, [R0])[0],
                  _touch_poses(rng, H_E_T, tip, [R0 @ _rand_rot(rng, 0.3)], behind)[0],
                  _touch_poses(rng, H_E_T, tip, [R0 @ _rand_rot(rng, 0.3)], side)[0]])
    res = tcp_abc_2point(H, H_E_T[:3, 3])
    # angle error ~ touch error / lever arm: 0.05 mm / 100 mm = 0.03 deg per axis
    assert _angle_deg(res.H[:3, :3].T @ R_true) < 0.15
    assert np.allclose(np.linalg.det(res.H[:3, :3]), 1.0)
    with pytest.raises(InvalidInput):   # the -X point is the TCP itself: no axis
        tcp_abc_2point(np.array([H[0], H[0], H[2]]), H_E_T[:3, 3])


def _base_truth(rng: np.random.Generator) -> np.ndarray:
    return make_transform(_rand_rot(rng, 0.4), [0.9, -0.2, 0.15])


@pytest.mark.parametrize("seed", SEEDS)
def test_base_3point_and_least_squares_recover_the_base(seed: int) -> None:
    rng = np.random.default_rng(seed)
    H = _base_truth(rng)

    def touch(local: list[list[float]]) -> np.ndarray:
        q = np.asarray(local, float)
        return q @ H[:3, :3].T + H[:3, 3] + rng.normal(size=q.shape) * NOISE

    # 3-point: origin, on +X 400 mm, in the XY plane 300 mm off the X axis
    p3 = touch([[0, 0, 0], [0.4, 0, 0], [0.2, 0.3, 0]])
    r3 = base_3point(p3)
    assert r3.kind == "base"
    # The 3-point origin IS one touch: its error is that touch's noise (0.05 mm per axis,
    # 0.087 mm RMS in 3D), so 0.1 mm is not a bound it can promise; the least-squares
    # variants below average and meet 0.1 mm / 0.05 deg.
    assert np.linalg.norm(r3.H[:3, 3] - H[:3, 3]) < 0.25e-3
    assert _angle_deg(r3.H[:3, :3].T @ H[:3, :3]) < 0.05
    # least squares, KUKA roles repeated: 4 origin, 4 on +X, 4 in XY
    local = ([[0, 0, 0]] * 4 + [[x, 0, 0] for x in (0.1, 0.2, 0.3, 0.4)]
             + [[x, y, 0] for x, y in ((0.1, 0.3), (0.3, 0.3), (0.2, 0.15), (0.0, 0.25))])
    roles = ["origin"] * 4 + ["x"] * 4 + ["xy"] * 4
    rl = base_least_squares(touch(local), roles=roles)
    assert np.linalg.norm(rl.H[:3, 3] - H[:3, 3]) < 0.1e-3
    assert _angle_deg(rl.H[:3, :3].T @ H[:3, :3]) < 0.05
    assert rl.verdict.ok and rl.residuals.shape == (12,)
    # least squares on nominal reference marks (Kabsch)
    nom = np.array([[0, 0, 0], [0.4, 0, 0], [0.4, 0.3, 0], [0, 0.3, 0], [0.2, 0.15, 0.1],
                    [0.1, 0.25, 0.05]])
    rk = base_least_squares(touch(nom.tolist()), nominal=nom)
    assert np.linalg.norm(rk.H[:3, 3] - H[:3, 3]) < 0.1e-3
    assert _angle_deg(rk.H[:3, :3].T @ H[:3, :3]) < 0.05
    assert not rk.conditioning.degenerate


def test_base_degenerate_and_bad_points_are_reported() -> None:
    with pytest.raises(InvalidInput) as e:
        base_3point([[0, 0, 0], [0.4, 0, 0], [0.8, 0, 0]])   # collinear
    assert e.value.field == "points"
    line = np.array([[x, 0, 0] for x in (0.0, 0.1, 0.2, 0.3)])
    r = base_least_squares(line + np.array([0.5, 0, 0]), nominal=line)
    assert r.conditioning.degenerate and not r.verdict.ok
    assert any("rx" in w for w in r.conditioning.weak_directions)
    nom = np.array([[0, 0, 0], [0.4, 0, 0], [0.4, 0.3, 0], [0, 0.3, 0]])
    meas = nom.copy()
    meas[2] += [0, 0, 3e-3]                                  # one mark off by 3 mm
    r = base_least_squares(meas, nominal=nom)
    assert not r.verdict.ok and r.verdict.worst == 2
    with pytest.raises(InvalidInput) as e:
        base_least_squares(nom, roles=["origin", "x", "x", "zz"])
    assert e.value.field == "roles" and "zz" in e.value.message


def _curved_part():
    # a ~390 mm free-form part (8 Gaussian bumps on a sphere): no symmetry to slide along
    return generate.blob(radius=0.15, bumps=8, amplitude=0.8, width=0.4, seed=3)


@pytest.mark.parametrize("seed", SEEDS)
def test_registration_from_6_points_within_0_2_mm_0_1_deg(seed: int) -> None:
    mesh = _curved_part()
    pts_P = suggest_touch_points(mesh, 6)
    rng = np.random.default_rng(seed)
    H_cad = make_transform(None, [0.8, 0.1, 0.2])
    # the real part: a few mm and up to ~1 deg off the CAD pose
    H_true = H_cad @ make_transform(_rand_rot(rng, 0.01), rng.uniform(-2e-3, 2e-3, 3))
    pts_W = pts_P @ H_true[:3, :3].T + H_true[:3, 3] + rng.normal(size=(6, 3)) * NOISE
    res = register_part(pts_W, mesh, H_cad)
    D = inv(H_true) @ res.H
    assert np.linalg.norm(D[:3, 3]) < 0.2e-3
    assert _angle_deg(D[:3, :3]) < 0.1
    assert res.verdict.ok and not res.conditioning.degenerate
    assert res.residuals.shape == (6,)
    # at the CAD pose the points are off the surface by about the misplacement
    assert max(abs(d) for d in res.extra["signed_distance_cad_mm"]) > 0.3
    corr = res.extra["correction_from_cad"]["translation_mm"]
    assert np.allclose(corr, (inv(H_cad) @ H_true)[:3, 3] * 1e3, atol=0.3)


def test_registration_rejects_an_outlier_touch() -> None:
    mesh = _curved_part()
    pts_P = suggest_touch_points(mesh, 10)
    H_true = make_transform(None, [0.8, 0.1, 0.2])
    pts_W = pts_P + H_true[:3, 3]
    _, _, fid = trimesh.proximity.closest_point(mesh, pts_P[4:5])
    pts_W[4] += 3e-3 * mesh.face_normals[fid[0]]        # a burr: 3 mm off the surface
    res = register_part(pts_W, mesh, H_true @ make_transform(None, [1e-3, -1e-3, 1e-3]))
    D = inv(H_true) @ res.H
    assert np.linalg.norm(D[:3, 3]) < 0.3e-3           # Huber keeps the pose
    assert not res.verdict.ok and res.verdict.worst == 4
    assert res.extra["weights"][4] < 0.5


def test_registration_degenerate_points_on_one_box_face_are_reported() -> None:
    box = generate.box((0.3, 0.2, 0.1))
    top = np.array([[0.1, 0.05, 0.05], [-0.1, 0.02, 0.05], [0.0, -0.08, 0.05],
                    [0.05, -0.05, 0.05], [-0.12, 0.08, 0.05], [0.0, 0.0, 0.05]])
    H_cad = make_transform(None, [0.7, 0.0, 0.1])
    res = register_part(top + H_cad[:3, 3] + [0.001, 0.002, 0.0005], box, H_cad)
    c = res.conditioning
    assert c.degenerate and c.rank == 3 and not res.verdict.ok
    assert set(c.weak_directions) == {"translation x", "translation y", "rotation about z"}
    assert "do not constrain all six DoF" in res.verdict.message
    # the free DoF stay at the CAD pose, the constrained one (z) is measured
    assert abs(res.H[2, 3] - (H_cad[2, 3] + 0.0005)) < 1e-6
    assert np.allclose(res.H[:2, 3], H_cad[:2, 3], atol=1e-6)
