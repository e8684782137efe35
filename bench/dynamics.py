"""Bench for torque-limited timing (issue 27) on the iiwa drawing path (Tab. 5.1 scenario).

The 1,024-pose meander of ``cellsvc.scenarios.drawing`` is planned once (optimal planner,
Tab. 5.1 options) and
then timed four ways: velocity/acceleration only vs torque-limited (toppra's
JointTorqueConstraint, RNEA with the tool load), each with no tool load and a 5 kg load 0.3 m
past the flange. Two limit sets: the robot's defaults (a_max = 2 v_max) and "fast"
accelerations (40 rad/s^2: in practice velocity-only, where the torque limit binds). Per
case: cycle time, peak torque use per joint (RNEA on the Hermite samples of the timed
trajectory), TOPPRA time, and the RNEA verification time per second of motion (median of
``--repeat``).

    .venv/bin/python bench/dynamics.py [--repeat 3]
Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellsvc.dynamics import dynamics_model
from cellsvc.model.cell import ToolLoad
from cellsvc.planning import plan
from cellsvc.planning.setup import PlanningSetup
from cellsvc.scenarios.drawing import drawing_scenario
from cellsvc.timing import TimingOptions, time_parametrize
from cellsvc.timing.torque import TorqueLimits, hermite_samples

LOAD5 = ToolLoad(mass=5.0, com=(0.0, 0.0, 0.3))


def _cell(sc: Any, load: ToolLoad | None, fast: bool) -> Any:
    tool = sc.cell.tool.model_copy(update={"load": load})
    lim = {"a_max": np.full(7, 40.0)} if fast else {}
    return sc.cell.model_copy(update={"tool": tool, "limits": sc.cell.limits.model_copy(
        update=lim)})


def _case(sc: Any, q: np.ndarray, load: ToolLoad | None, fast: bool, torque: bool,
          repeat: int) -> dict[str, Any]:
    cell = _cell(sc, load, fast)
    setup = PlanningSetup.build(cell, sc.path, sc.process)
    opts = TimingOptions(torque_limited=torque)
    walls, tr = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        tr = time_parametrize(setup, q, opts)
        walls.append(time.perf_counter() - t0)
    assert tr is not None
    dyn = dynamics_model(setup)
    assert dyn.tau_max is not None
    tl = TorqueLimits(dyn, dyn.tau_max)
    ver = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        _, Q, QD, QDD = hermite_samples(tr.t, tr.q, tr.qd)
        tau = dyn.torques(Q, QD, QDD)
        ver.append(time.perf_counter() - t0)
    use = np.abs(tau).max(axis=0) / tl.tau_max
    return {"cycle_s": round(tr.duration, 4),
            "peak_torque_use": [round(float(u), 3) for u in use],
            "toppra_s": round(float(tr.report["toppra"]["time_s"]), 4),
            "timing_wall_s": round(statistics.median(walls), 4),
            "rnea_verify_ms_per_motion_s": round(1e3 * statistics.median(ver) / tr.duration,
                                                 3),
            "rnea_samples": len(Q)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    sc = drawing_scenario()
    setup = PlanningSetup.build(sc.cell, sc.path, sc.process)
    t0 = time.perf_counter()
    res = plan(sc.cell, sc.path, sc.process, planner="optimal", **sc.options)
    print(f"plan: ok={res.ok} in {time.perf_counter() - t0:.1f} s, {len(sc.path)} poses")
    if not res.ok:
        raise SystemExit("the drawing path did not plan")
    # the plan touches the A6/A7 limits (120 deg, 175 deg) exactly and the smoothing fit then
    # overshoots them by < 1 mrad (Infeasible in the joint-limit check, with or without
    # torque limits): the bench times the plan pulled 2 mrad inside the limits (TCP < 0.3 mm)
    r = setup.robot
    q = np.clip(np.asarray(res.q), r.q_min + 2e-3, r.q_max - 2e-3)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"load {os.getloadavg()[0]:.2f}")
    out: dict[str, Any] = {}
    for fast in (False, True):
        for kg, load in ((0, None), (5, LOAD5)):
            for torque in (False, True):
                key = (f"{'fast_acc' if fast else 'default'}_{kg}kg_"
                       f"{'torque' if torque else 'vel_acc'}")
                r = _case(sc, q, load, fast, torque, args.repeat)
                print(key, json.dumps(r))
                out[key] = r
    figures: dict[str, Any] = {}
    for key, r in out.items():
        figures[f"{key}_cycle_s"] = r["cycle_s"]
        figures[f"{key}_peak_torque_use_max"] = max(r["peak_torque_use"])
        figures[f"{key}_toppra_s"] = r["toppra_s"]
        figures[f"{key}_rnea_verify_ms_per_motion_s"] = r["rnea_verify_ms_per_motion_s"]
    for lim in ("default", "fast_acc"):
        for kg in (0, 5):
            a, b = out[f"{lim}_{kg}kg_vel_acc"], out[f"{lim}_{kg}kg_torque"]
            figures[f"{lim}_{kg}kg_cycle_ratio_torque_over_vel_acc"] = round(
                b["cycle_s"] / a["cycle_s"], 4)
    figures["load_avg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
