"""Validation scenario of issue 5: KR8 R1620, trim tool (4.13), 20 trim contours around a
sole outline. Coarse settings (100-150 poses per contour); the full map is in bench/."""

from __future__ import annotations

import numpy as np
import pytest

from cellsvc.kinematics import robot_model
from cellsvc.placement import commission, optimize_tcp, placement_map
from cellsvc.planning import plan
from cellsvc.scenarios.trim import (
    BASE_BOUNDS_THESIS,
    H_E_6,
    TCP_BOUNDS_THESIS,
    trim_cell,
    trim_joint_limits,
    trim_paths,
)

LIMITS = trim_joint_limits(robot_model("kuka_kr8_r1620"))
X_SOME = (0.9, 0.0)  # x_B^W where only some contours run with the existing tool


@pytest.fixture(scope="module")
def paths150() -> list:
    return trim_paths(n_paths=20, n_poses=150)


def test_base_map_has_three_plateaus(tmp_path) -> None:  # type: ignore[no-untyped-def]
    paths = trim_paths(n_paths=20, n_poses=100)
    m = placement_map(trim_cell(), paths, over="base", bounds=BASE_BOUNDS_THESIS, grid=(7, 5),
                      base_variable="base_w_in_b", q_min=LIMITS[0], q_max=LIMITS[1])
    p = m.plateaus()
    assert p["all"] >= 1 and p["some"] >= 1 and p["none"] >= 1, p
    # The objective is ordered like the plateaus: every "all" point beats every "none" point.
    ne = m.n_executable
    assert m.values[ne == 20].min() > m.values[ne == 0].max()
    out = m.save_png(str(tmp_path / "base.png"), mark=np.array(X_SOME))
    assert (tmp_path / "base.png").stat().st_size > 1000 and out.endswith(".png")


def test_tcp_optimiser_makes_all_contours_executable(paths150: list) -> None:
    cell = trim_cell(X_SOME)
    before = [plan(cell, p, q_min=LIMITS[0]) for p in paths150]
    n_before = sum(r.ok for r in before)
    assert 0 < n_before < len(paths150)  # "some" plateau with the existing tool
    res = optimize_tcp(cell, paths150, bounds=TCP_BOUNDS_THESIS, frame=H_E_6, budget=80,
                       seed=0, q_min=LIMITS[0], q_max=LIMITS[1], executable_bonus=10.0,
                       target=10.0)
    assert res.before.n_executable == n_before
    assert res.after.all_executable
    assert np.all(res.x >= TCP_BOUNDS_THESIS[0]) and np.all(res.x <= TCP_BOUNDS_THESIS[1])
    # Independent check: re-plan every contour with the new tool through the public API.
    after = [plan(res.cell, p, q_min=LIMITS[0]) for p in paths150]
    assert all(r.ok for r in after), [r.failure for r in after if not r.ok][:2]
    for r, p in zip(after, paths150, strict=True):
        # the plan contract may have densified the path between the poses: the rows of the
        # input poses (original_index >= 0) reach them exactly
        q = r.q
        if r.path is not None:
            orig = np.asarray(r.report["original_index"])
            q = r.q[orig >= 0]
        H = robot_model("kuka_kr8_r1620").fk_batch(q)
        from cellsvc.kinematics import CellKinematics

        assert np.abs(CellKinematics(res.cell).flange_targets(p.poses) - H).max() < 1e-8


def test_commissioning_report(tmp_path) -> None:  # type: ignore[no-untyped-def]
    paths = trim_paths(n_paths=20, n_poses=150)
    rep = commission(trim_cell(X_SOME), paths, tcp_bounds=TCP_BOUNDS_THESIS, tcp_frame=H_E_6,
                     base_bounds=BASE_BOUNDS_THESIS, base_variable="base_w_in_b",
                     budget=40, seed=0, map_grid=(4, 3), out_dir=str(tmp_path),
                     q_min=LIMITS[0], q_max=LIMITS[1])
    assert not rep.all_executable
    assert len(rep.paths) == 20 and any(r["executable"] for r in rep.paths)
    failed = [r for r in rep.paths if not r["executable"]]
    assert all(r["failure"]["reason"] in ("joint_limit", "continuity", "singularity", "reach")
               for r in failed)
    assert rep.tcp_proposal is not None and rep.tcp_proposal["found"]
    assert all(r["executable"] for r in rep.tcp_proposal["verified_paths"])
    assert rep.base_proposal is not None
    if rep.base_proposal["found"]:
        assert all(r["executable"] for r in rep.base_proposal["verified_paths"])
    assert {"base_before", "base_after_tcp"} <= set(rep.maps)
    assert all((tmp_path / f"{k}.png").exists() for k in rep.maps)
    d = rep.to_dict()
    assert d["tcp_proposal"]["found"] and len(d["maps"]["base_before"]["values"]) == 12
