"""Report building as functions over data: human summary values, base maps (one path
included), the commissioning HTML with controller-ready proposals, the viewer's scene."""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cellsvc.kinematics import CellKinematics, robot_model
from cellsvc.model import ManufacturingPath
from cellsvc.placement import commission, placement_map
from cellsvc.reports import format as fmt
from cellsvc.scenarios.trim import (
    BASE_BOUNDS_THESIS,
    H_E_6,
    TCP_BOUNDS_THESIS,
    trim_cell,
    trim_joint_limits,
    trim_paths,
)
from cellsvc.units import kuka_frame_to_matrix
from cellsvc.viewer import scene_for, three_js, viewer_html

LIMITS = trim_joint_limits(robot_model("kuka_kr8_r1620"))


def test_summary_values_are_human() -> None:
    rows = {k: v for k, v, _ in fmt.rows({
        "plan_ok": True, "plan_hash": "a" * 64, "cycle_time_s": 12.3456,
        "min_joint_margin": 0.21934, "no_ik_poses": list(range(108)),
        "max_orientation_deviation_deg": 11.04, "timings_s": {"plan_s": 1.234}})}
    assert rows["Plan status"] == "executable"
    assert rows["Plan identity (hash)"] == "aaaaaaaaaaaa…"
    assert rows["Cycle time"] == "12.35 s"
    assert rows["Smallest joint margin (1 = centred, 0 = at a limit)"] == "0.219"
    assert rows["No ik poses"] == "0, 1, 2, 3, 4, 5, 6, 7, … (108 in all)"
    assert rows["Largest orientation deviation used"] == "11.04°"
    assert rows["Compute time"] == "plan 1.23 s"


@pytest.mark.parametrize("n_paths", [1, 3])
def test_base_map_png_reads_and_marks(n_paths: int) -> None:
    paths = trim_paths(n_paths=n_paths, n_poses=40)
    m = placement_map(trim_cell(), paths, over="base", bounds=BASE_BOUNDS_THESIS, grid=(5, 4),
                      base_variable="base_w_in_b", q_min=LIMITS[0], q_max=LIMITS[1])
    png = m.to_png(title="before", mark=np.array([0.9, 0.0]), proposed=np.array([0.3, 0.9]),
                   frame="W in B")  # one path used to crash: "Contour levels must be increasing"
    im = Image.open(io.BytesIO(png))
    assert im.size[0] >= 600 and np.asarray(im.convert("L")).var() > 100


def test_commissioning_html_with_controller_frames(tmp_path: Path) -> None:
    paths = trim_paths(n_paths=3, n_poses=60)
    cell = trim_cell((0.9, 0.0))
    with pytest.raises(Exception, match="map budget"):
        commission(cell, paths, base_bounds=BASE_BOUNDS_THESIS, map_grid=(60, 60))
    # one path (the map used to crash), not executable as is; both proposals exist for it
    rep = commission(cell, paths[:1], tcp_bounds=TCP_BOUNDS_THESIS, tcp_frame=H_E_6,
                     base_bounds=BASE_BOUNDS_THESIS, base_variable="base_w_in_b", budget=16,
                     map_grid=(4, 4), out_dir=str(tmp_path), q_min=LIMITS[0], q_max=LIMITS[1])
    html = (tmp_path / "commissioning.html").read_text()
    assert (tmp_path / "base_before.png").stat().st_size > 5000
    assert "as is" in html and "after the TCP change" in html and "data:image/png" in html
    assert not rep.all_executable and rep.tcp_proposal and rep.base_proposal
    assert rep.tcp_proposal["found"] and rep.base_proposal["found"]
    num = r"([-\d.]+)"
    frame = r"=\{X " + num + ",Y " + num + ",Z " + num + ",A " + num + ",B " + num + ",C " + num
    # the literals are the proposals in mm/deg (units.py round trip); the first is the new one
    m = re.search(r"TOOL_DATA(?:\[\d+\])?" + frame, html)
    assert m is not None
    H = kuka_frame_to_matrix([float(x) for x in m.groups()])
    assert np.abs(H - np.asarray(rep.tcp_proposal["tcp"])).max() < 1e-3
    m = re.search(r"BASE_DATA(?:\[\d+\])?" + frame, html)
    assert m is not None
    H_B_P = np.linalg.inv(np.asarray(rep.base_proposal["base"])) @ cell.workpiece_pose
    assert np.abs(kuka_frame_to_matrix([float(x) for x in m.groups()]) - H_B_P).max() < 1e-3


def test_scene_chain_reproduces_pinocchio_fk() -> None:
    """The chain shipped to the browser, composed in numpy exactly as viewer.js does."""
    from cellsvc.transforms import make_transform

    for cell in (trim_cell(), trim_cell().model_copy(update={"robot": "kuka_lbr_iiwa14_r820"})):
        path = ManufacturingPath.from_poses(np.stack([make_transform(None, [0, 0, 0])] * 3))
        sc = scene_for(cell, path)
        ck = CellKinematics(cell)
        rng = np.random.default_rng(0)
        for _ in range(5):
            q = rng.uniform(ck.robot.q_min, ck.robot.q_max)
            links: list[np.ndarray] = []
            for j in sc["chain"]["joints"]:
                parent = np.asarray(sc["base"]) if j["parent"] < 0 else links[j["parent"]]
                a, th = np.asarray(j["axis"]), q[j["q_index"]]
                K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
                M = np.eye(4)
                M[:3, :3] = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
                links.append(parent @ np.asarray(j["placement"]) @ M)
            ref = ck.H_W_B @ ck.robot.joint_frames(q)
            assert np.abs(np.stack(links) - ref).max() < 1e-6


def test_viewer_fragment_is_self_contained() -> None:
    js = three_js()
    assert js.startswith("(function(){") and "window.THREE={" in js and "export{" not in js
    sc = {"title": "</script><script>alert(1)</script>"}
    html = viewer_html(sc, include_assets=False)
    assert "</script><script>alert" not in html  # data cannot close its script element
    assert (Path(__file__).parents[2] / "cellsvc/viewer/static/three/LICENSE").exists()
