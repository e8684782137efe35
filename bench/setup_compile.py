"""The compiled planning setup: what compiling once costs, and how often a job compiles.

* build: median time of ``PlanningSetup.build`` (validation, robot with limits, frame chain)
  plus the flange targets of a 1,024-pose path, KR8 R1620 and LBR iiwa 14 R820;
* reuse: median time of the fast planner on a setup that is already compiled vs the earlier
  entry point ``plan(cell, path, ...)`` that compiles it first (same plan);
* compilations per pipeline job: ``CellKinematics`` constructions during one in-process run
  of the KR8 demo job (earlier versions built it 5 times per job).

Run: .venv/bin/python bench/setup_compile.py [--repeat N]. The last line of output is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

import cellsvc.kinematics.cell as kcell
from cellsvc.kinematics import robot_model
from cellsvc.model import Cell, ManufacturingPath
from cellsvc.planning import FastOptions, plan
from cellsvc.planning.setup import PlanningSetup


def _path(robot: str, n: int) -> ManufacturingPath:
    r = robot_model(robot)
    q0 = np.deg2rad([10, -80, 95, 30, 20, 40]) if r.dof == 6 else \
        np.deg2rad([0, 30, 0, -80, 0, 60, 0])
    Q = q0 + np.linspace(0, 0.4, n)[:, None]
    return ManufacturingPath.from_poses(r.fk_batch(Q))


def _median(fn, repeat: int) -> float:  # type: ignore[no-untyped-def]
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def _compilations_per_job() -> int:
    from cellsvc.demo import demo_jobs
    from cellsvc.pipeline import PipelineSpec, run_pipeline

    count = [0]
    orig = kcell.CellKinematics.__init__

    def counted(self, *a, **k):  # type: ignore[no-untyped-def]
        count[0] += 1
        orig(self, *a, **k)

    job = demo_jobs()[0]
    payload = dict(job["payload"])
    blob = job["resources"]["workpiece"]["data"]
    payload["cell"] = job["resources"]["cell"]["body"]
    payload["workpiece"] = {"artifact": "0" * 64, "file_type": "stl", "units": "mm"}
    payload["feasibility_map"] = False
    spec = PipelineSpec.model_validate(payload)
    kcell.CellKinematics.__init__ = counted  # type: ignore[method-assign]
    try:
        run_pipeline(spec, get_artifact=lambda a: blob)
    finally:
        kcell.CellKinematics.__init__ = orig  # type: ignore[method-assign]
    return count[0]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} cores, {platform.machine()}, load {load:.1f}")
    out: dict[str, float] = {}
    for tag, robot in (("kr8", "kuka_kr8_r1620"), ("iiwa", "kuka_lbr_iiwa14_r820")):
        path = _path(robot, 1024)
        cell = Cell(robot=robot)
        t = _median(lambda c=cell, p=path: PlanningSetup.build(c, p, "drawing").flange_targets,
                    args.repeat)
        out[f"build_{tag}_1024_ms"] = round(t * 1e3, 3)
        print(f"{tag}: build + flange targets of 1024 poses {t * 1e3:.2f} ms (median)")
    path = _path("kuka_kr8_r1620", 200)
    cell = Cell(robot="kuka_kr8_r1620")
    setup = PlanningSetup.build(cell, path, "drawing")
    plan(setup, FastOptions())  # warm up
    t_setup = _median(lambda: plan(setup, FastOptions()), args.repeat)
    t_old = _median(lambda: plan(cell, path, "drawing", planner="fast"), args.repeat)
    out["fast_kr8_200_on_setup_ms"] = round(t_setup * 1e3, 2)
    out["fast_kr8_200_compiling_ms"] = round(t_old * 1e3, 2)
    print(f"fast planner, 200 poses: {t_setup * 1e3:.1f} ms on a compiled setup, "
          f"{t_old * 1e3:.1f} ms compiling first (medians of {args.repeat})")
    n = _compilations_per_job()
    out["kinematics_compilations_per_pipeline_job"] = n
    print(f"CellKinematics constructions in one pipeline job (KR8 demo): {n}")
    out["load_avg_1min"] = round(load, 2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
