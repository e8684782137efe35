"""More known answers: negative curvature, free-form blob, grazing rays, solver agreement,
process presets (Tab. 5.1/5.2) and JSON-serialisable reports."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cellsvc.errors import Infeasible, InvalidInput
from cellsvc.geometry import generate as g
from cellsvc.geometry import load_poses, project
from cellsvc.geometry.lscm import face_jacobian_svd, lscm
from cellsvc.model import ManufacturingPath, ProcessSpec


def test_lscm_circle_on_saddle_stays_round() -> None:
    sad = g.saddle(R=0.1, size=0.2, n=61)  # principal curvatures +-10 1/m
    path = project(sad, g.circle(0.02), method="lscm", anchor=(0, 0, 0), direction=(1, 0, 0))
    p = path.positions
    # Surface points: z = (x^2 - y^2) / (2R)
    assert np.abs(p[:, 2] - (p[:, 0] ** 2 - p[:, 1] ** 2) / 0.2).max() < 2e-4
    r3 = np.linalg.norm(p, axis=1)  # chord distance from the saddle point
    assert (r3.max() - r3.min()) / r3.mean() < 0.03
    s = path.report["segments"][0]
    assert s["conformal_distortion_max"] < 1.05 and s["angle_distortion_deg_max"] < 3.0
    par = project(sad, g.circle(0.02), method="parallel", anchor=(0, 0, 0),
                  plane_normal=(0, 0, 1), direction=(1, 0, 0))
    # Parallel keeps the top view exactly (samples on the pattern polygon, chord tol 0.1 mm);
    # its surface length is longer than the pattern's.
    r_xy = np.hypot(par.positions[:, 0], par.positions[:, 1])
    assert r_xy.max() <= 0.02 + 1e-9 and r_xy.min() >= 0.02 - 1.01e-4
    assert par.report["segments"][0]["length_ratio"] > 1.0


def test_blob_star_lscm_is_nearly_conformal() -> None:
    blob = g.blob(resolution=24)
    path = project(blob, g.star(5, 0.03, 0.012), method="lscm", approach_distance=0.01)
    s = path.report["summary"]
    assert s["conformal_distortion_max"] < 1.15
    assert 0.85 < s["length_ratio_worst"] < 1.15
    # Points on the surface (closest-point distance ~ 0).
    import trimesh

    d = np.abs(trimesh.proximity.signed_distance(blob, path.positions[:50]))
    assert d.max() < 1e-9


def test_parallel_grazing_is_reported_without_misses() -> None:
    sph = g.sphere(0.1, 4)
    with pytest.raises(Infeasible) as e:
        project(sph, g.circle(0.098), method="parallel", anchor=(0, 0, 0.1),
                plane_normal=(0, 0, 1), resolution=None)
    d = e.value.details
    assert not d["misses"] and d["grazing"]
    assert all(a > 75.0 for _, _, a in d["grazing"])
    # The same circle passes with a looser incidence limit.
    ok = project(sph, g.circle(0.098), method="parallel", anchor=(0, 0, 0.1),
                 plane_normal=(0, 0, 1), resolution=None, max_incidence=math.radians(85))
    assert len(ok) == len(g.circle(0.098)[0])


def test_lscm_scipy_matches_igl() -> None:
    sad = g.saddle(R=0.1, size=0.2, n=25)
    V, F = np.asarray(sad.vertices), np.asarray(sad.faces)
    a = lscm(V, F, solver="scipy")
    b = lscm(V, F, solver="igl")
    assert np.abs(a - b).max() < 1e-9
    s1, s2 = face_jacobian_svd(a[F], V[F])
    assert np.median(s1 / s2) < 1.05
    with pytest.raises(InvalidInput):
        lscm(V, F, solver="dense")


def test_report_is_json_and_path_round_trips() -> None:
    path = project(g.box(), g.logo(0.05), method="parallel", approach_distance=0.01)
    text = json.dumps(path.report)
    assert "segments" in json.loads(text)
    again = ManufacturingPath.model_validate_json(path.model_dump_json())
    assert np.allclose(again.poses, path.poses)
    assert [s.kind for s in again.segments] == [s.kind for s in path.segments]


def test_pose_kind_column_and_segments() -> None:
    csv = ("x,y,z,qw,qx,qy,qz,segment,kind\n"
           "0,0,0.05,1,0,0,0,0,approach\n0,0,0,1,0,0,0,1,process\n0.01,0,0,1,0,0,0,1,process\n"
           "0.01,0,0.05,1,0,0,0,2,retract\n")
    path = load_poses(csv)
    assert [s.kind for s in path.segments] == ["approach", "process", "retract"]
    with pytest.raises(InvalidInput) as e:
        load_poses(csv.replace("retract", "teleport"))
    assert e.value.field == "poses[3].kind"


def test_process_presets_match_thesis_tables() -> None:
    deg = math.pi / 180
    d = ProcessSpec.preset("drawing").tolerances  # Tab. 5.1
    assert d["x"].mode == d["y"].mode == d["z"].mode == "exact"
    assert (d["rx"].min, d["rx"].max) == pytest.approx((-40 * deg, 40 * deg))
    assert (d["ry"].min, d["ry"].max) == pytest.approx((-40 * deg, 40 * deg))
    assert (d["rz"].min, d["rz"].max) == pytest.approx((-20 * deg, 20 * deg))
    s = ProcessSpec.preset("spraying")  # Tab. 5.2
    t = s.tolerances
    assert t["x"].mode == t["y"].mode == "exact" and t["rx"].mode == t["ry"].mode == "exact"
    assert (t["z"].min, t["z"].max) == pytest.approx((-0.055, 0.045))
    assert s.redundant_axes == ["rz"]
    assert ProcessSpec.preset("welding").tolerances["rz"].mode == "free"
    assert ProcessSpec.preset("cutting").tilt_cone is not None
    with pytest.raises(InvalidInput):
        ProcessSpec.preset("juggling")


def test_transition_does_not_cut_through_the_workpiece() -> None:
    sph = g.sphere(0.1, 4)
    pat = [np.array([[-0.12, 0.0], [-0.11, 0.0]]), np.array([[0.11, 0.0], [0.12, 0.0]])]
    # strokes ~65 deg around the sphere: LSCM shortens them (ratio 0.79); this test is about
    # the transition, so the distortion limit is lifted
    path = project(sph, pat, method="lscm", anchor=(0, 0, 0.1), approach_distance=0.01,
                   distortion_limits={})
    assert path.report["transition_bulges"]  # the straight line would cut the sphere
    tr = next(s for s in path.segments if s.kind == "transition")
    r = np.linalg.norm(path.positions[tr.start:tr.stop], axis=1)
    assert r.min() >= 0.1 + 0.005 - 1e-9  # clear by half the approach distance
    # Close strokes need no bulge.
    near = project(sph, g.logo(0.04), method="lscm", anchor=(0, 0, 0.1),
                   approach_distance=0.01)
    assert near.report["transition_bulges"] == []
