"""Mesh, pattern and pose-list import: checks, repairs, units, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from cellsvc.errors import InvalidInput
from cellsvc.geometry import generate as g
from cellsvc.geometry import load_mesh, load_pattern, load_poses, project
from cellsvc.transforms import rot_z
from cellsvc.units import kuka_frame_to_matrix

# ----------------------------------------------------------------------------- meshes


@pytest.mark.parametrize("ft", ["stl", "obj", "ply", "glb"])
def test_load_mesh_formats_and_units(tmp_path: Path, ft: str) -> None:
    box_mm = g.box((300.0, 200.0, 100.0), max_edge=25.0)
    data = box_mm.export(file_type=ft)
    f = tmp_path / f"part.{ft}"
    f.write_bytes(data if isinstance(data, bytes) else data.encode())
    m = load_mesh(f, units="mm")
    assert np.allclose(m.extents, [0.3, 0.2, 0.1], atol=1e-6)
    rep = m.metadata["cellsvc_report"]
    assert rep["watertight"] and rep["faces"] == len(box_mm.faces)
    assert rep["units"] == "mm" and not rep["warnings"]
    # Same from bytes, with and without file_type (sniffed from the content).
    m2 = load_mesh(f.read_bytes(), units="mm", file_type=ft)
    assert np.allclose(m2.extents, m.extents)
    m3 = load_mesh(f.read_bytes(), units="mm")
    assert np.allclose(m3.extents, m.extents)
    # An already loaded trimesh is accepted too (copied, scaled).
    assert np.allclose(load_mesh(box_mm, units="mm").extents, m.extents)


def test_load_mesh_repairs_and_reports() -> None:
    b = g.box()
    F = np.asarray(b.faces).copy()
    F[7] = F[7][::-1]  # one flipped face
    F = np.vstack([F, F[:2], [[0, 0, 1]]])  # 2 duplicates, 1 degenerate
    bad = trimesh.Trimesh(b.vertices, F, process=False)
    m = load_mesh(bad.export(file_type="ply"), units="m", file_type="ply")
    rep = m.metadata["cellsvc_report"]
    assert rep["degenerate_faces"] == 1 and rep["duplicate_faces"] == 2
    assert any("winding" in x for x in rep["fixed"])
    assert rep["watertight"] and rep["winding_consistent"] and m.volume > 0
    assert len(m.faces) == len(b.faces)


def test_load_mesh_open_surface_reported() -> None:
    m = load_mesh(g.saddle().export(file_type="stl"), units="m", file_type="stl")
    rep = m.metadata["cellsvc_report"]
    assert not rep["watertight"] and rep["boundary_edges"] > 0


def test_load_mesh_units_warning() -> None:
    stl = g.box().export(file_type="stl")
    with pytest.raises(InvalidInput) as e:  # 0.3 mm box: implausible, needs confirmation
        load_mesh(stl, units="mm", file_type="stl")
    assert e.value.field == "units" and "m" in e.value.details["plausible_units"]
    m = load_mesh(stl, units="mm", file_type="stl", force=True)
    assert m.metadata["cellsvc_report"]["warnings"]


@pytest.mark.parametrize(
    ("data", "ft", "field"),
    [
        (b"", "stl", "mesh"),
        (b"solid empty\nendsolid empty\n", "stl", "mesh"),
        (b"this is not a ply", "ply", "mesh"),
        (b"v 0 0 0\nv 1 0 0\n", "obj", "mesh"),
        (b"\x00\x01 binary junk", None, "file_type"),
        (b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "obj", "mesh.vertices[0]"),
    ],
)
def test_load_mesh_rejects(data: bytes, ft: str | None, field: str) -> None:
    with pytest.raises(InvalidInput) as e:
        load_mesh(data, units="m", file_type=ft)
    assert e.value.field == field


def test_load_mesh_limits_and_args(tmp_path: Path) -> None:
    with pytest.raises(InvalidInput) as e:
        load_mesh(g.box().export(file_type="stl"), units="m", file_type="stl", max_faces=100)
    assert e.value.field == "mesh"
    with pytest.raises(InvalidInput) as e:
        load_mesh(tmp_path / "missing.stl")
    assert e.value.field == "mesh"
    with pytest.raises(InvalidInput) as e:
        load_mesh(b"", units="furlong", file_type="stl")
    assert e.value.field == "units"


# ----------------------------------------------------------------------------- patterns

SVG = """<svg xmlns="http://www.w3.org/2000/svg" width="100mm" height="50mm"
 viewBox="0 0 200 100">
 <g transform="translate(20,20)">
  <path id="p" d="M0 0 L 20 0 C 40 0 40 20 20 20 Z M 60 60 Q 80 80 100 60"/>
  <circle cx="100" cy="40" r="20"/>
  <rect x="0" y="40" width="20" height="10" transform="rotate(0)"/>
  <polyline points="0,70 10,80 20,70"/>
  <polygon points="120,0 140,0 130,10"/>
  <ellipse cx="150" cy="60" rx="10" ry="5"/>
 </g>
</svg>"""


def test_load_svg(tmp_path: Path) -> None:
    f = tmp_path / "logo.svg"
    f.write_text(SVG)
    pat = load_pattern(f, center=False)
    # 2 subpaths of the path + circle + rect + polyline + polygon + ellipse
    assert len(pat) == 7
    assert pat.closed == [True, False, True, True, False, True, True]
    # viewBox 200 units -> 100 mm: 1 unit = 0.5 mm; y flipped.
    circ = pat[2]
    centre = np.array([(20 + 100) * 0.5e-3, -(20 + 40) * 0.5e-3])
    r = np.linalg.norm(circ - centre, axis=1)
    assert r.max() == pytest.approx(0.010, abs=1e-6)  # samples on the circle
    # chordal tolerance 0.1 mm: chord midpoints within 0.1 mm of the circle
    mids = 0.5 * (circ[1:] + circ[:-1])
    assert 0.010 - np.linalg.norm(mids - centre, axis=1).min() <= 1e-4 + 1e-12
    rect = pat[3]
    assert np.ptp(rect[:, 0]) == pytest.approx(0.010) and np.ptp(rect[:, 1]) == pytest.approx(0.005)
    fine = load_pattern(f, tol=1e-5, center=False)
    assert len(fine[2]) > len(circ)
    # Default: centred for SVG.
    lo, hi = load_pattern(SVG).bounds()
    assert np.allclose(lo + hi, 0.0, atol=1e-12)


def test_svg_without_physical_units_is_mm() -> None:
    pat = load_pattern('<svg xmlns="http://www.w3.org/2000/svg"><line x1="0" y1="0" '
                       'x2="10" y2="0"/></svg>', center=False)
    assert np.allclose(pat[0], [[0, 0], [0.01, 0]])
    pat2 = load_pattern('<svg xmlns="http://www.w3.org/2000/svg"><line x1="0" y1="0" '
                        'x2="10" y2="0"/></svg>', center=False, svg_unit=1e-4)
    assert np.allclose(pat2[0], [[0, 0], [0.001, 0]])


def test_json_and_lists_and_parametric(tmp_path: Path) -> None:
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"units": "mm", "segments": [[[0, 0], [10, 0], [10, 5]],
                                                         [[20, 0], [30, 0]]]}))
    pat = load_pattern(f)
    assert len(pat) == 2 and np.allclose(pat[0][1], [0.01, 0])
    assert len(load_pattern([[0, 0], [0.01, 0]])) == 1
    assert len(load_pattern([np.zeros((2, 2)), np.ones((3, 2))])) == 2
    par = load_pattern(lambda t: np.column_stack([0.02 * np.cos(t), 0.02 * np.sin(t)]),
                       t_range=(0, 2 * np.pi), tol=1e-5)
    assert np.allclose(np.linalg.norm(par[0], axis=1), 0.02)
    n = len(par[0]) - 1
    assert 0.02 * (1 - np.cos(np.pi / n)) <= 1e-5  # chordal tolerance met


@pytest.mark.parametrize(
    ("src", "field"),
    [
        ('{"segments": [[[0, 0], [1]]]}', "pattern.segments[0]"),
        ('{"nothing": 1}', "pattern.segments"),
        ("<svg xmlns='http://www.w3.org/2000/svg'></svg>", "pattern"),
        ("missing_file.svg", "pattern"),
        ([np.array([[0.0, 0.0], [np.inf, 0.0]])], "pattern[0][1]"),
        ([], "pattern"),
    ],
)
def test_bad_patterns(src, field: str) -> None:
    with pytest.raises(InvalidInput) as e:
        load_pattern(src)
    assert e.value.field == field


def test_svg_pattern_projects() -> None:
    path = project(g.box(), load_pattern(SVG), method="lscm", approach_distance=0.005)
    assert sum(s.kind == "process" for s in path.segments) == 7


# ----------------------------------------------------------------------------- poses


def test_load_poses_quat_csv(tmp_path: Path) -> None:
    f = tmp_path / "poses.csv"
    f.write_text("# comment\nx,y,z,qw,qx,qy,qz,segment\n0,0,0,1,0,0,0,1\n0.1,0,0,1,0,0,0,1\n"
                 "0.2,0,0,0.70710678,0,0,0.70710678,2\n")
    path = load_poses(f)
    assert len(path) == 3 and [(s.start, s.stop) for s in path.segments] == [(0, 2), (2, 3)]
    assert np.allclose(path.poses[2, :3, :3], rot_z(np.pi / 2), atol=1e-8)
    assert np.allclose(path.positions[1], [0.1, 0, 0])


def test_load_poses_kuka_json() -> None:
    text = json.dumps({"convention": "kuka", "poses": [
        {"X": 100, "Y": -50, "Z": 300, "A": 30, "B": -20, "C": 170}]})
    path = load_poses(text, format="json")
    assert np.allclose(path.poses[0], kuka_frame_to_matrix([100, -50, 300, 30, -20, 170]))
    csv = "X,Y,Z,A,B,C\n100,-50,300,30,-20,170\n"
    assert np.allclose(load_poses(csv, convention="kuka").poses, path.poses)


@pytest.mark.parametrize(
    ("text", "kw", "field"),
    [
        ("x,y,z,qw,qx,qy,qz\n0,0,0,1,0,0,0\n0,0,0,0.9,0,0,0\n", {}, "poses[1].quaternion"),
        ("x,y,z,qw,qx,qy,qz\n0,0,0,1,0,0,0\n0,zero,0,1,0,0,0\n", {}, "poses[1]"),
        ("x,y,z,qw\n0,0,0,1\n", {}, "poses.header"),
        ("0,0,0,1,0,0\n", {}, "poses[0]"),
        ("X,Y,Z,A,B,C\n0,0,0,0,0,nan\n", {"convention": "kuka"}, "poses[0]"),
        ("", {}, "poses"),
        ("x,y,z,qw,qx,qy,qz\n0,0,0,1,0,0,0\n", {"convention": "euler"}, "convention"),
        ('[{"x": 0, "y": 0}]', {}, "poses[0]"),
    ],
)
def test_bad_pose_lists(text: str, kw: dict, field: str) -> None:
    with pytest.raises(InvalidInput) as e:
        load_poses(text, **kw)
    assert e.value.field == field
