"""Honest report figures: the Fidelity and Controller summaries as tables with units, the
controller-simulated cycle beside the planned one, one source for every utilisation
percentage (plot title, caption, summary), the amber joint-margin flag."""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import pytest

from cellsvc.demo import demo_jobs
from cellsvc.geometry import generate
from cellsvc.model import Cell
from cellsvc.planning import FastOptions, build_setup, plan
from cellsvc.reports import ReportLimits, ReportScene, build_report, plots

FIDELITY = {"plan": {"before_repair": {"round": 0, "poses": 90, "ok": True, "samples": 399,
                                       "max_x_mm": 0.0613, "violating_spans": 0},
                     "ok": True, "samples": 399, "max_x_mm": 0.0613, "violating_spans": 0},
            "trajectory": {"before_repair": {"ok": False, "samples": 2290, "max_x_mm": 0.2184,
                                             "violating_spans": 4},
                           "rounds": 1, "inserted_poses": 36, "ok": True, "samples": 2450,
                           "max_x_mm": 0.0504, "violating_spans": 0}}
CONTROLLER = {"kuka_krl": {"model": "krc4-spline-lookahead", "ipo_s": 0.012, "moves": 143,
                           "planned_duration_s": 6.6198, "simulated_duration_s": 7.1105,
                           "duration_ratio": 1.0741, "first_slowdowns": [25, 26],
                           "process_tcp_speed_planned_mm_s_median": 49.94}}


@pytest.fixture(scope="module")
def timed() -> tuple[Any, Any, Any]:
    from cellsvc.timing import TimingOptions, time_parametrize

    cell = Cell.model_validate(demo_jobs()[0]["resources"]["cell"]["body"])
    setup = build_setup(cell, generate.planar_path(generate.circle(radius=0.04), z=0.0),
                        "drawing")
    res = plan(setup, FastOptions())
    traj = time_parametrize(setup, res, TimingOptions(mode="time_optimal"))
    return setup, res, traj


def _text(html: str) -> str:
    return re.sub(r"<[^>]+>", " ", html)


def test_fidelity_and_controller_are_tables_with_units(timed: tuple[Any, Any, Any]) -> None:
    setup, res, _traj = timed
    summary = {"plan_ok": True, "cycle_time_s": 6.62, "fidelity": FIDELITY,
               "controller": CONTROLLER}
    html = build_report(title="t", summary=summary, plan=res, traj=None,
                        where=ReportScene(setup=setup))
    text = _text(html)
    assert "Before repair: Round" not in text and "Process tcp speed planned" not in text
    fid = re.search(r"<table class='grid fidelity'>(.*?)</table>", html, re.S)
    ctl = re.search(r"<table class='grid controller'>(.*?)</table>", html, re.S)
    assert fid and ctl
    assert fid.group(1).count("<tr>") == 1 + 3  # header, plan, trajectory before + after
    assert "x (mm)" in fid.group(1) and "36 poses inserted" in fid.group(1)
    assert ">0.2184<" in fid.group(1) and ">4<" in fid.group(1)
    c = _text(ctl.group(1))
    assert "Cycle time, controller-simulated" in c and "7.111 s" in c and "12.0 ms" in c
    assert "49.9 mm/s" in c and "25, 26" in c
    # the simulated cycle beside the planned one, at the top
    assert re.search(r"cycle 6\.62 s planned · 7\.11 s controller-simulated \(kuka_krl, "
                     r"\+7\.4%\)", text)


def test_utilisation_percentages_have_one_source(timed: tuple[Any, Any, Any]) -> None:
    setup, res, traj = timed
    lim = traj.report["limits"]
    v_max, a_max = np.asarray(lim["v_max"]), np.asarray(lim["a_max"])
    peaks = plots.utilisation_peaks(traj, v_max, a_max)
    # the summary's figures are the timing verification's: the same numbers
    assert peaks["acceleration"][0] == pytest.approx(max(traj.report["utilisation"]
                                                         ["acceleration"]), rel=1e-9)
    assert peaks["velocity"][0] == pytest.approx(max(traj.report["utilisation"]["velocity"]),
                                                 rel=1e-9)
    html = build_report(title="t", summary={"utilisation": traj.report["utilisation"]},
                        plan=res, traj=traj, where=ReportScene(setup=setup),
                        limits=ReportLimits(v_max=v_max, a_max=a_max))
    cap = re.search(r"<figcaption>(1\.0 is the limit[^<]*)</figcaption>", html)
    assert cap
    pct = f"{peaks['acceleration'][0]:.0%}"
    assert f"acceleration peak {pct}" in cap.group(1)
    assert f"acceleration {pct}" in _text(html)  # the summary row says the same
    verdict = "within its limits" if peaks["acceleration"][0] <= 1.001 else "exceeded"
    assert verdict in cap.group(1)


def test_caption_says_when_a_limit_is_exceeded() -> None:
    cap = plots.utilisation_caption({"velocity": (0.5, 0), "acceleration": (1.12, 3)})
    assert "acceleration peak 112% (A4)" in cap and "acceleration limit is exceeded" in cap


def test_low_margin_is_amber_in_the_report(timed: tuple[Any, Any, Any]) -> None:
    setup, res, _traj = timed
    html = build_report(title="t", summary={"plan_ok": True, "joint_margin_warning":
                                            "A4 comes within 0.27° of its limit"},
                        plan=res, where=ReportScene(setup=setup))
    assert "badge amber" in html and "<div class='amberbox'>" in html
    assert "badge ok" not in html
    ok = build_report(title="t", summary={"plan_ok": True}, plan=res,
                      where=ReportScene(setup=setup))
    assert "badge ok" in ok and "<div class='amberbox'>" not in ok


def test_base_map_shows_a_proposal_on_the_box_edge_whole_and_names_the_frame() -> None:
    import io

    from PIL import Image

    from cellsvc.kinematics import robot_model
    from cellsvc.placement import placement_map
    from cellsvc.scenarios.trim import BASE_BOUNDS_THESIS, trim_cell, trim_joint_limits, trim_paths

    lim = trim_joint_limits(robot_model("kuka_kr8_r1620"))
    m = placement_map(trim_cell(), trim_paths(n_paths=1, n_poses=30), over="base",
                      bounds=BASE_BOUNDS_THESIS, grid=(4, 4), base_variable="base_w_in_b",
                      q_min=lim[0], q_max=lim[1])
    lo, hi = (np.asarray(b, dtype=float) for b in BASE_BOUNDS_THESIS)  # (x, y) min, max

    def star_pixels(at: np.ndarray) -> int:
        png = m.to_png(title="t", proposed=at, frame="the world origin W seen from B")
        im = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
        return int(((np.abs(im[..., 0] - 255) < 20) & (np.abs(im[..., 1] - 59) < 25)
                    & (np.abs(im[..., 2] - 48) < 25)).sum())

    inside = star_pixels((lo + hi) / 2)
    corner = star_pixels(np.array([hi[0], lo[1]]))
    assert inside > 50 and corner >= 0.85 * inside, (inside, corner)


def test_unreachable_failure_states_units_and_the_reach() -> None:
    """A part 3 m away: the failure says metres and what the arm reaches (not a bare
    'distance_from_base = 2.562')."""
    body = {**demo_jobs()[0]["resources"]["cell"]["body"],
            "workpiece_pose": [[1, 0, 0, 3.0], [0, 1, 0, 0], [0, 0, 1, 0.3], [0, 0, 0, 1]]}
    setup = build_setup(Cell.model_validate(body),
                        generate.planar_path(generate.circle(radius=0.02), z=0.0), "drawing")
    res = plan(setup, FastOptions())
    assert not res.ok and res.failure is not None and res.failure.reason == "reach"
    msg = res.failure.message
    m = re.search(r"distance_from_base = (\d+\.\d+) m \(the flange target is (\d+\.\d+) m "
                  r"from the shoulder \(A2\), beyond the arm's reach of (\d+\.\d+) m\)", msg)
    assert m, msg
    assert float(m.group(2)) > float(m.group(3)) > 1.0
    html = build_report(title="t", summary={"plan_ok": False}, plan=res,
                        where=ReportScene(setup=setup))
    # the failure box: the constraint with its unit, not a bare number
    assert "flange target 3.0" in _text(html) and " m from the robot base" in _text(html)
    assert not re.search(r"distance_from_base = \d+\.\d+\)", _text(html))


def test_commissioning_table_flags_a_low_margin_path_amber() -> None:
    from types import SimpleNamespace

    from cellsvc.reports.commission import build_commission_report

    cell = Cell.model_validate(demo_jobs()[0]["resources"]["cell"]["body"])
    low = {"low": True, "distance_rad": 0.0047, "joint": 3,
           "message": "A4 comes within 0.27° (0.0047 rad) of its limit at pose 12"}
    rep = SimpleNamespace(all_executable=True, tcp_proposal=None, base_proposal=None, paths=[
        {"path": 0, "executable": True, "min_joint_margin": 0.0015, "margin": low},
        {"path": 1, "executable": True, "min_joint_margin": 0.27,
         "margin": {"low": False, "distance_rad": 0.9, "joint": 1}}])
    html = build_commission_report(rep, cell)
    rows = re.findall(r"<tr><td>(\d)</td>(.*?)</tr>", html, re.S)
    assert len(rows) == 2
    assert "class='amber'" in rows[0][1] and "yes, low margin" in rows[0][1]
    assert "0.3° to A4" in rows[0][1] and "A4 comes within 0.27°" in rows[0][1]
    assert "class='y'>yes<" in rows[1][1] and "amber" not in rows[1][1]
