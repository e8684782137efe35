"""Placement on the queue: a commissioning job fans candidate evaluations out as child
jobs and reaches exactly the result of the local optimiser (same seed, same budget)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cellsvc.kinematics import robot_model
from cellsvc.placement import commission
from cellsvc.scenarios.trim import (
    H_E_6,
    TCP_BOUNDS_THESIS,
    trim_cell,
    trim_joint_limits,
    trim_paths,
)


def test_commission_job_fans_out_and_matches_local(tmp_path: Path) -> None:
    from cellsvc.demo import Demo

    q_min, q_max = trim_joint_limits(robot_model("kuka_kr8_r1620"))
    cell = trim_cell((0.9, 0.0))
    paths = trim_paths(n_paths=6, n_poses=60)
    kw = {"tcp_bounds": TCP_BOUNDS_THESIS, "tcp_frame": H_E_6, "budget": 12, "seed": 3,
          "map_grid": None, "q_min": q_min, "q_max": q_max}
    local = commission(cell, paths, None, **kw)

    demo = Demo(tmp_path / "out", None)
    try:
        payload = {
            "cell": cell.model_dump(mode="json"),
            "paths": [p.model_dump(mode="json") for p in paths],
            "tcp_bounds": [TCP_BOUNDS_THESIS[0].tolist(), TCP_BOUNDS_THESIS[1].tolist()],
            "tcp_frame": H_E_6.tolist(), "budget": 12, "seed": 3, "map_grid": None,
            "q_min": q_min.tolist(), "q_max": q_max.tolist(), "distributed": True,
        }
        job = demo.wait(demo.submit("commission", payload), timeout_s=600)
        assert job["state"] == "succeeded", job["error"]
        res = job["result"]
        assert res["child_evaluations"] >= 12
        assert res["child_jobs"] >= 3  # batches of candidates per child job
        assert res["all_executable"] == local.all_executable
        assert [r["executable"] for r in res["paths"]] == [r["executable"]
                                                           for r in local.paths]
        if local.tcp_proposal is not None:
            assert res["tcp_proposal"]["found"] == local.tcp_proposal["found"]
            if local.tcp_proposal["found"]:
                np.testing.assert_allclose(res["tcp_proposal"]["x"],
                                           local.tcp_proposal["x"], atol=1e-12)
        assert any(a["name"] == "commissioning.json" for a in res["artifacts"])
        # the children really ran as jobs of their own
        from cellsvc.store import repo

        with demo.queue.session() as s:
            kids, _ = repo.list_jobs(s, "demo", parent_id=job["id"], limit=200)
        assert len(kids) == res["child_jobs"]
    finally:
        demo.close()
