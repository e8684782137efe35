"""Bench of commissioning in the cell (issue 28).

- Registration of a ~390 mm free-form part (generated blob) from touched points: time and
  pose error (translation mm, rotation deg; median and worst over trials) vs noise
  (0.05, 0.1, 0.2 mm per axis) and the number of points (4, 6, 10, 20); the points are the
  greedy D-optimal touch plan (``suggest_touch_points``), the part off the CAD pose by up
  to 2 mm / 1 deg.
- Misplacement robustness (12 directions, prescan + bisection) per program: a 21-pose line
  on a saddle and a 1024-pose spraying program (KR8 R1620, Tab. 5.2); time, evaluations
  and the symmetric bands.

Usage: .venv/bin/python bench/calibration.py [--trials 20] [--quick]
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

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np
from scipy.spatial.transform import Rotation

from cellsvc.calibration import register_part
from cellsvc.calibration.registration import suggest_touch_points
from cellsvc.calibration.robustness import misplacement_robustness
from cellsvc.geometry import generate, load_mesh, project
from cellsvc.model import Cell, ProcessSpec, Tool
from cellsvc.planning import plan
from cellsvc.transforms import inv, make_transform, rot_y


def registration(trials: int, noises: list[float], counts: list[int]) -> dict[str, Any]:
    mesh = generate.blob(radius=0.15, bumps=8, amplitude=0.8, width=0.4, seed=3)
    H_cad = make_transform(None, [0.8, 0.1, 0.2])
    out: dict[str, Any] = {}
    for n in counts:
        pts_P = suggest_touch_points(mesh, n)
        for noise in noises:
            et, er, dt = [], [], []
            for k in range(trials):
                rng = np.random.default_rng(1000 + k)
                D = make_transform(Rotation.from_rotvec(rng.normal(size=3) * 0.01).as_matrix(),
                                   rng.uniform(-2e-3, 2e-3, 3))
                H_true = H_cad @ D
                p = pts_P @ H_true[:3, :3].T + H_true[:3, 3] + rng.normal(size=(n, 3)) * noise
                t0 = time.perf_counter()
                res = register_part(p, mesh, H_cad)
                dt.append(time.perf_counter() - t0)
                E = inv(H_true) @ res.H
                et.append(np.linalg.norm(E[:3, 3]) * 1e3)
                er.append(np.degrees(Rotation.from_matrix(E[:3, :3]).magnitude()))
            key = f"reg_n{n}_noise{noise * 1e3:.2f}mm"
            out[f"{key}_time_ms_median"] = round(float(np.median(dt)) * 1e3, 2)
            out[f"{key}_trans_err_mm_median"] = round(float(np.median(et)), 4)
            out[f"{key}_trans_err_mm_max"] = round(float(np.max(et)), 4)
            out[f"{key}_rot_err_deg_median"] = round(float(np.median(er)), 4)
            out[f"{key}_rot_err_deg_max"] = round(float(np.max(er)), 4)
            print(f"registration n={n:2d} noise={noise * 1e3:.2f} mm: "
                  f"{np.median(dt) * 1e3:7.1f} ms, translation {np.median(et):.3f} "
                  f"(max {np.max(et):.3f}) mm, rotation {np.median(er):.4f} "
                  f"(max {np.max(er):.4f}) deg", flush=True)
    return out


def _line_program() -> tuple[Any, Any, Any, Any]:
    mesh = load_mesh(generate.saddle(), units="m")
    pat = [np.column_stack([np.linspace(-0.04, 0.04, 21), np.zeros(21)])]
    path = project(mesh, pat, method="parallel", resolution=0.004)
    cell = Cell(robot="kuka_kr8_r1620",
                tool=Tool(name="pen", tcp=make_transform(rot_y(np.pi / 2), [0.15, 0.0, 0])),
                workpiece_pose=make_transform(None, [0.9, 0.0, 0.3]))
    proc = ProcessSpec.preset("spraying")
    res = plan(cell, path, proc)
    return cell, path, proc, res


def _spraying_program(poses: int) -> tuple[Any, Any, Any, Any]:
    from cellsvc.scenarios.spraying import spraying_scenario

    scn = spraying_scenario(n_poses=poses)
    res = plan(scn.cell, scn.path, scn.process, planner="graph")
    return scn.cell, scn.path, scn.process, res


def robustness(quick: bool) -> dict[str, Any]:
    out: dict[str, Any] = {}
    programs = [("line21", _line_program)]
    if not quick:
        programs.append(("spraying1024", lambda: _spraying_program(1024)))
    for name, make in programs:
        cell, path, proc, res = make()
        if not res.ok:
            print(f"robustness {name}: the plan failed ({res.failure}); skipped", flush=True)
            continue
        times, rep = [], None
        for _ in range(3):
            rep = misplacement_robustness(cell, path, proc, res.q)
            times.append(rep.seconds)
        assert rep is not None
        ev = sum(d.evaluations for d in rep.limits)
        out[f"robust_{name}_time_s_median"] = round(float(np.median(times)), 3)
        out[f"robust_{name}_evaluations"] = ev
        out[f"robust_{name}_poses"] = len(path)
        for ax, v in rep.symmetric().items():
            unit = "deg" if ax.startswith("r") else "mm"
            out[f"robust_{name}_{ax}_{unit}"] = round(float(np.degrees(v) if unit == "deg"
                                                            else v * 1e3), 4)
        print(f"robustness {name} ({len(path)} poses): {np.median(times):.2f} s, "
              f"{ev} evaluations; {rep.sentence()}", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    trials = 5 if args.quick else args.trials
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {load}", flush=True)
    figs: dict[str, Any] = {"load_1min": load}
    figs.update(registration(trials, [0.05e-3, 0.1e-3, 0.2e-3],
                             [6] if args.quick else [4, 6, 10, 20]))
    figs.update(robustness(args.quick))
    print(json.dumps(figs))


if __name__ == "__main__":
    main()
