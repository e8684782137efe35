"""Bench of base placement with the optimisation planner ((5.39), thesis 5.4; issue 17).

The drawing scenario (iiwa 14, Tab. 5.1, 1,024 poses): the base position x, y within
±0.1 m of the nominal one, objective the (5.37) cost over ``orientation_eps`` (as in the
thesis), the surrogate optimiser with a budget of 16 candidates, each planned with 6 starts.
Candidates are planned two at a time in two processes (``parallel=2``; the result does not
depend on it). Target: <= 30 s on 2 cores. ``--baseline`` also runs today's arrangement
before issue 17 (one candidate at a time, starts in 2 processes, the reference engine).

Usage: .venv/bin/python bench/base_placement.py [--poses 1024] [--budget 16] [--baseline]
Ends with one JSON line of the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from cellsvc.placement.optimal_base import optimize_base_optimal
from cellsvc.scenarios.drawing import drawing_scenario


def _run(scn: Any, budget: int, parallel: int, **opts: Any) -> dict[str, Any]:
    x0 = np.asarray(scn.cell.base, float)[:2, 3]
    w0, c0 = time.perf_counter(), time.process_time()
    out = optimize_base_optimal(scn.cell, scn.path, scn.process,
                                bounds=(x0 - 0.1, x0 + 0.1), dims=("x", "y"),
                                chi=("orientation_eps",), budget=budget, parallel=parallel,
                                max_starts=6, **{**scn.options, **opts})
    wall = time.perf_counter() - w0
    return {"wall_s": wall, "parent_cpu_s": time.process_time() - c0,
            "candidates": len(out.evaluations),
            "feasible": sum(1 for e in out.evaluations if e["ok"]),
            "cost": out.cost, "position_offset_mm": ((out.position - x0) * 1e3).round(2).tolist()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=1024)
    ap.add_argument("--budget", type=int, default=16)
    ap.add_argument("--baseline", action="store_true",
                    help="also one candidate at a time, reference engine (slow: minutes)")
    a = ap.parse_args()
    print(f"machine: {platform.platform()}, cpu_count={os.cpu_count()}, "
          f"python {platform.python_version()}, load {os.getloadavg()[0]:.2f}")
    scn = drawing_scenario(n_poses=a.poses)
    figs: dict[str, Any] = {"poses": a.poses, "budget": a.budget, "cpu_count": os.cpu_count()}
    r = _run(scn, a.budget, 2)
    print(f"new: {a.budget} candidates, 2 at a time: {r['wall_s']:.1f} s, "
          f"{r['feasible']}/{r['candidates']} feasible, best (5.37) cost {r['cost']:.4f} at "
          f"{r['position_offset_mm']} mm from the nominal base")
    figs.update({"placement_s": round(r["wall_s"], 2), "placement_cost": r["cost"],
                 "placement_feasible": r["feasible"], "placement_candidates": r["candidates"]})
    if a.baseline:
        b = _run(scn, a.budget, 1, workers=2, engine="reference")
        print(f"baseline (one at a time, reference engine): {b['wall_s']:.1f} s, best cost "
              f"{b['cost']:.4f}")
        figs.update({"placement_baseline_s": round(b["wall_s"], 2),
                     "placement_baseline_cost": b["cost"]})
    print("target: <= 30 s (issue 17)")
    figs["load_avg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(figs))


if __name__ == "__main__":
    main()
