"""What an integrator sees in the viewer (issue 25), in headless chromium: links, tool and
obstacles turn red at the colliding time from the shipped per-sample distances (the
fixture is not red when clear), the fit-to-part camera fills the canvas with the path
(screenshot-level), frame labels never overlap, the timeline has numbered time ticks, the
controller-simulated cycle stands beside the planned one, corner stops inside a process
segment are process (pen down), not air moves."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cellsvc.demo import demo_jobs
from cellsvc.geometry import generate
from cellsvc.model import Cell, ManufacturingPath
from cellsvc.planning import FastOptions, build_setup, plan
from cellsvc.timing import TimingOptions, time_parametrize
from cellsvc.timing.trajectory import TimedSegment, TimedTrajectory
from cellsvc.transforms import make_transform
from cellsvc.viewer import scene_data, scene_for, viewer_html
from tests.browser.conftest import Console


def _page(path: Path, scene: dict[str, Any]) -> Path:
    path.write_text("<!doctype html><meta charset='utf-8'><body style='margin:0'>"
                    + viewer_html(scene) + "</body>")
    return path


@pytest.fixture(scope="module")
def collision_scene(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any],
                                                                       float, float]:
    """A KR8 drawing a circle, planned without collision checking, and a ball placed on
    the wrist where it is at mid-cycle: the plan runs through it."""
    body = demo_jobs()[0]["resources"]["cell"]["body"]
    path = generate.planar_path(generate.circle(radius=0.06), z=0.0)
    free = build_setup(Cell.model_validate(body), path, "drawing")
    res = plan(free, FastOptions(collision=False))
    traj = time_parametrize(free, res, TimingOptions(mode="process_speed"))
    seg = next(s for s in traj.segments if s.kind == "process")
    k_hit = (seg.start + seg.stop) // 2
    q_hit = traj.q[k_hit]
    H = free.kin.H_W_B @ free.robot.joint_frames(q_hit)[3]  # the wrist (A4) frame
    cell = Cell.model_validate({**body, "obstacles": [
        {"name": "ball", "shape": {"type": "sphere", "radius": 0.04},
         "pose": make_transform(None, H[:3, 3])}]})
    setup = build_setup(cell, path, "drawing")
    scene = scene_data(setup, res, traj, controller_cycle={"kuka_krl": traj.duration * 1.074})
    p = _page(tmp_path_factory.mktemp("viewer") / "collision.html", scene)
    return p, scene, float(traj.t[k_hit]), float(traj.t[seg.start])


def _open(pg: Any, path: Path) -> None:
    pg.goto(path.as_uri())
    pg.wait_for_function("window.cellsvcViewer && window.cellsvcViewer.ready", timeout=15000)


def _red_pixels(png: bytes) -> int:
    from PIL import Image

    im = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    return int(((im[..., 0] > 170) & (im[..., 1] < 60) & (im[..., 2] < 60)).sum())


def test_collision_turns_the_link_and_obstacle_red_at_that_time(
        page: tuple[Any, Console], collision_scene: Any) -> None:
    pg, con = page
    path, scene, t_hit, _ = collision_scene
    c = scene["contacts"]
    names = [e["name"] for e in c["entities"]]
    assert "ball" in names and any(n.startswith("link") for n in names)
    D = np.asarray(c["distance_mm"], dtype=float)
    i_hit = int(np.argmin(np.abs(np.asarray(c["t"]) - t_hit)))
    assert D[i_hit, names.index("ball")] <= 0.0  # the checker sees the penetration
    i_far = int(np.argmax(D[:, names.index("ball")]))
    _open(pg, path)
    st = pg.evaluate(f"window.cellsvcViewer.seek({c['t'][i_hit]})")
    hl = st["highlight"]
    assert hl["ball"] == "contact"
    red_links = [n for n in names if n.startswith("link") and hl[n] == "contact"]
    assert red_links, hl
    pg.wait_for_timeout(200)
    canvas = pg.locator(".cv-stage canvas")
    hit_red = _red_pixels(canvas.screenshot())
    assert "CONTACT" in pg.inner_text(".cv-readout")
    st = pg.evaluate(f"window.cellsvcViewer.seek({c['t'][i_far]})")
    assert st["highlight"]["ball"] != "contact"
    assert all(st["highlight"][n] != "contact" for n in red_links)
    pg.wait_for_timeout(200)
    clear_red = _red_pixels(canvas.screenshot())
    assert hit_red > 200 and hit_red > 5 * max(clear_red, 1), (hit_red, clear_red)
    assert con.errors == [] and con.external == []


def test_fit_to_part_fills_the_canvas_with_the_path(page: tuple[Any, Console],
                                                    collision_scene: Any) -> None:
    from PIL import Image

    pg, con = page
    path, _, _, _ = collision_scene
    _open(pg, path)

    def path_share() -> float:
        pg.wait_for_timeout(200)
        png = pg.locator(".cv-stage canvas").screenshot()
        im = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
        # the path's segment colour (process blue #1f6fd1), drawn as line and points
        blue = ((np.abs(im[..., 0] - 31) < 40) & (np.abs(im[..., 1] - 111) < 40)
                & (np.abs(im[..., 2] - 209) < 40))
        ys, xs = np.nonzero(blue)
        if len(xs) < 20:
            return 0.0
        x0, x1 = np.percentile(xs, [0.5, 99.5])
        y0, y1 = np.percentile(ys, [0.5, 99.5])
        return float((x1 - x0) * (y1 - y0) / (im.shape[0] * im.shape[1]))

    cell_share = path_share()
    pg.click(".cv-fit-part")
    assert pg.evaluate("window.cellsvcViewer.state().fit") == "part"
    part_share = path_share()
    assert part_share >= 0.30, (cell_share, part_share)
    assert part_share > 3 * cell_share
    pg.click(".cv-fit-cell")
    assert pg.evaluate("window.cellsvcViewer.state().fit") == "cell"
    assert con.errors == []


def test_labels_do_not_overlap_and_time_is_on_the_axes(page: tuple[Any, Console],
                                                       collision_scene: Any) -> None:
    pg, con = page
    path, scene, _, _ = collision_scene
    _open(pg, path)
    for fit in ("cell", "part"):
        pg.evaluate(f"window.cellsvcViewer.fit('{fit}')")
        pg.wait_for_timeout(100)
        boxes = pg.evaluate("window.cellsvcViewer.labelBoxes()")
        assert {"W", "B (base)"} <= {b["text"] for b in boxes} or fit == "part"
        for i, a in enumerate(boxes):
            for b in boxes[i + 1:]:
                overlap = (a["x"] < b["x"] + b["w"] and b["x"] < a["x"] + a["w"]
                           and a["y"] < b["y"] + b["h"] and b["y"] < a["y"] + a["h"])
                assert not overlap, (fit, a, b)
    ticks = pg.evaluate("window.cellsvcViewer.timelineTicks()")
    dur = scene["trajectory"]["duration"]
    assert len(ticks) >= 3 and ticks[0] == "0"
    assert 0.5 * dur <= float(ticks[-1]) <= dur + 1e-9
    # the controller-simulated cycle stands beside the planned one
    text = pg.inner_text(".cv-time")
    assert f"{dur:.2f} s planned" in text
    assert f"{dur * 1.074:.2f} s controller-simulated (kuka_krl)" in text
    assert con.errors == []


def test_corner_stops_inside_a_process_segment_are_process() -> None:
    """The timing splits a process segment at a sharp corner (a 'transition' of ~30 ms
    where the tool stops on the part): the viewer must not call that an air move."""
    cell = Cell.model_validate(demo_jobs()[0]["resources"]["cell"]["body"])
    q0 = np.radians([0.0, -90.0, 90.0, 0.0, 45.0, 0.0])
    t = np.linspace(0.0, 3.0, 61)
    q = q0 + np.outer(np.sin(t), np.radians([5, 2, -3, 4, 2, 6]))
    qd = np.gradient(q, t, axis=0)
    # home 0-10, process 10-30, corner stop 30-32, process 32-50, home 50-60
    segs = [TimedSegment("home", 0, 10), TimedSegment("process", 10, 30),
            TimedSegment("transition", 30, 32), TimedSegment("process", 32, 50),
            TimedSegment("home", 50, 60)]
    path = ManufacturingPath.from_poses(np.stack([make_transform(None, [0.002 * i, 0, 0])
                                                  for i in range(20)]))
    traj = TimedTrajectory(t, q, qd, np.gradient(qd, t, axis=0), segs, "kuka_kr8_r1620")
    traj.report["waypoint_t"] = list(np.linspace(t[10], t[50], 20))
    sc = scene_for(cell, path, None, traj, contacts_on=False)
    ts, proc = np.asarray(sc["trajectory"]["t"]), np.asarray(sc["trajectory"]["process"])
    stop = (ts > t[30] + 1e-6) & (ts < t[32] - 1e-6)
    assert stop.any() and proc[stop].all()
    assert not proc[ts < t[10] - 1e-6].any() and not proc[ts > t[50] + 1e-6].any()
    assert proc[(ts > t[12]) & (ts < t[48])].all()


def test_urdf_visual_primitives_ride_on_their_links(page: tuple[Any, Console],
                                                    tmp_path: Path) -> None:
    """A URDF robot's <visual> boxes/cylinders are drawn on their links, posed by the same
    FK as pinocchio's frames; mesh visuals (files not uploaded) are counted as left out."""
    from cellsvc.kinematics import CellKinematics
    from cellsvc.kinematics.builtins import KR8_DH, KR8_Q_MAX, KR8_Q_MIN, KR8_V_MAX
    from cellsvc.kinematics.dh import dh_to_urdf

    urdf = dh_to_urdf(KR8_DH, KR8_Q_MIN, KR8_Q_MAX, KR8_V_MAX, "kr8_vis")
    vis = ("<visual><origin xyz='0.1 0.02 -0.03' rpy='0.3 -0.2 0.5'/><geometry>"
           "<box size='0.3 0.08 0.06'/></geometry></visual>"
           "<visual><geometry><mesh filename='package://kr8/link3.stl'/></geometry></visual>")
    urdf = urdf.replace('<link name="link_3"/>', f'<link name="link_3">{vis}</link>')
    urdf = urdf.replace('<link name="base_link"/>', "<link name='base_link'><visual><geometry>"
                        "<cylinder radius='0.15' length='0.1'/></geometry></visual></link>")
    cell = Cell.model_validate({"robot": {"kind": "urdf", "name": "kr8_vis", "urdf": urdf,
                                          "tip_link": "flange"}})
    ck = CellKinematics(cell)
    q0 = np.radians([10.0, -80.0, 95.0, 30.0, 20.0, 40.0])
    t = np.linspace(0.0, 2.0, 20)
    q = q0 + np.outer(t, np.radians([10, 5, -5, 20, 10, 30]))
    qd = np.gradient(q, t, axis=0)
    traj = TimedTrajectory(t, q, qd, np.gradient(qd, t, axis=0),
                           [TimedSegment("process", 0, 19)], "kr8_vis")
    path = ManufacturingPath.from_poses(np.stack([make_transform(None, [0.002 * i, 0, 0])
                                                  for i in range(5)]))
    scene = scene_for(cell, path, None, traj, contacts_on=False)
    assert len(scene["visuals"]) == 2 and scene["visuals_skipped"] == 1
    box = next(v for v in scene["visuals"] if v["type"] == "box")
    pg, con = page
    _open(pg, _page(tmp_path / "urdf.html", scene))
    model = ck.robot.model
    fr = model.frames[model.getFrameId("link_3")]
    import pinocchio as pin

    for tt in (0.0, 1.3):
        st = pg.evaluate(f"window.cellsvcViewer.seek({tt})")
        qq = np.asarray(st["q"])
        data = model.createData()
        pin.framesForwardKinematics(model, data, qq)
        ref = ck.H_W_B @ data.oMf[model.getFrameId("link_3")].homogeneous \
            @ np.linalg.inv(fr.placement.homogeneous) @ np.asarray(box["pose"])
        got = [np.asarray(m).reshape(4, 4) for m in st["visuals"]]
        assert min(np.abs(g - ref).max() for g in got) < 1e-5
    # the base cylinder sits on the base, not on a moving link
    assert any(np.abs(np.asarray(m).reshape(4, 4) - ck.H_W_B).max() < 1e-9
               for m in pg.evaluate("window.cellsvcViewer.state().visuals"))
    assert con.errors == []
