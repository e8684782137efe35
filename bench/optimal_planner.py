"""Bench of the optimisation-based planner (issue 6, thesis 5.5).

Both validation scenarios (drawing: iiwa 14, Tab. 5.1; spraying: KR8 R1620, Tab. 5.2) at
1024 poses with 6 starts on ``--workers`` processes:
- total planning time and per-pose solve time (median over every pose of every start),
  with collision terms and without (``collision=False``, 2 starts);
- side by side with scipy's SLSQP on the same per-pose problems (same objective,
  gradients, constraints and bounds, all from the same ``PoseProblem.evaluate`` code;
  collision terms off so the constraint count is fixed as SLSQP needs), started at the
  same point, timed interleaved (wall and CPU): SLSQP's ftol is the loosest of 1e-6..1e-12
  that reproduces its own ftol=1e-12 answer within 1e-8 in cost; accuracy of both is the
  cost gap to the best known optimum and the max constraint violation;
- the ``graph`` planner of the fast-planner issue on the same scenarios;
- both engines of the planner (issue 17) in the same run, interleaved: ``compiled``
  (numba kernels, the default; the figures without prefix) and ``reference`` (today's
  numpy implementation; ``reference_*``), each with its (5.37) cost; CPU time includes
  the worker processes (``resource.RUSAGE_CHILDREN``).
Thesis (i7-8700K): drawing 70 ms/pose single core, 90 s total; spraying 36 ms/pose, 60 s.

Usage: .venv/bin/python bench/optimal_planner.py [--poses 1024] [--starts 6] [--workers 2]
       [--quick]
Ends with one JSON line of the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from typing import Any

# One BLAS thread (as the CLI does): the core's products are tiny; set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from cellsvc.model import ManufacturingPath
from cellsvc.planning import plan
from cellsvc.planning.optimal.planner import Context, _options
from cellsvc.planning.optimal.solver import solve_sqp
from cellsvc.planning.setup import PlanningSetup
from cellsvc.scenarios.drawing import drawing_scenario
from cellsvc.scenarios.spraying import spraying_scenario

SLSQP_FTOLS = (1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12)
ACCURACY_COST = 1e-8        # cost gap to the best known optimum that counts as "equal"
ACCURACY_VIOLATION = 1e-6   # hard constraints (m / rad)
ENGINES = ("compiled", "reference")


def _cpu() -> float:
    """CPU seconds of this process and of its finished children (the worker pools)."""
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + c.ru_utime + c.ru_stime


def _slsqp(prob: Any, xs: np.ndarray, ftol: float) -> tuple[Any, float, float, int, int]:
    """scipy SLSQP on the per-pose problem: objective, gradient, constraints and their
    Jacobians all from ``prob.evaluate`` (our evaluation code, one call per distinct x,
    shared by f/g/c/J as SLSQP asks for them separately). Returns
    (evaluation at the result, wall s, cpu s, iterations, distinct evaluations)."""
    from scipy.optimize import minimize

    cache: dict[bytes, Any] = {}
    n_ev = [0]

    def ev(x: np.ndarray) -> Any:
        key = x.tobytes()
        e = cache.get(key)
        if e is None:
            cache.clear()
            e = cache[key] = prob.evaluate(np.array(x))
            n_ev[0] += 1
        return e

    e0 = prob.evaluate(xs)
    cons = []
    if e0.c_eq.size:
        cons.append({"type": "eq", "fun": lambda x: ev(x).c_eq, "jac": lambda x: ev(x).J_eq})
    if e0.c_in.size:
        cons.append({"type": "ineq", "fun": lambda x: -ev(x).c_in,
                     "jac": lambda x: -ev(x).J_in})
    bounds = list(zip(prob.lb, prob.ub, strict=True))
    w0, c0 = time.perf_counter(), time.process_time()
    s = minimize(lambda x: ev(x).f, xs, jac=lambda x: ev(x).g, method="SLSQP",
                 bounds=bounds, constraints=cons, options={"ftol": ftol, "maxiter": 200})
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return prob.evaluate(np.asarray(s.x, dtype=float)), wall, cpu, int(s.nit), n_ev[0]


def _slsqp_compare(scn: Any, Q: np.ndarray, n_probs: int, n_calib: int = 25
                   ) -> dict[str, Any]:
    """Per-pose problems k = 1..n_probs of the planned path (no collision rows), both
    solvers started where the planner starts (its extrapolation of q_{k-1}).

    Accuracy is measured against the best known optimum of each problem (the lower cost of
    ours and of SLSQP at ftol=1e-12, among points within the constraint tolerance). SLSQP's
    ftol is the loosest of SLSQP_FTOLS that gives its own ftol=1e-12 answer (within 1e-8
    in cost on the first ``n_calib`` problems), so it is not slowed by needless precision."""
    # SLSQP calls the reference engine's evaluate (as before issue 17); ours runs on both.
    o = _options({**scn.options, "collision": False, "engine": "reference"})
    ctx = Context(PlanningSetup.build(scn.cell, scn.path, scn.process), o)
    ctx_c = Context(ctx.setup, {**o, "engine": "compiled"})
    probs, probs_c = [], []
    for k in range(1, min(n_probs + 1, len(Q))):
        xs = Q[k - 1] if k < 2 else (2 * Q[k - 1] - Q[k - 2] if k < 3
                                     else 3 * Q[k - 1] - 3 * Q[k - 2] + Q[k - 3])
        prob = ctx.problem(k, Q[k - 1], o["max_joint_step"])
        probs.append((prob, np.clip(xs, prob.lb, prob.ub)))
        probs_c.append(ctx_c.problem(k, Q[k - 1], o["max_joint_step"]))
    def best(fs: list[tuple[float, float]]) -> float:
        ok = [f for f, v in fs if v <= ACCURACY_VIOLATION]
        return min(ok) if ok else float("nan")

    # SLSQP's ftol: the loosest that still lands on its own ftol=1e-12 solution (cost
    # within 1e-8 on every calibration problem, constraints within 1e-6): tighter only
    # costs iterations, looser changes the answer.
    tight = [_slsqp(p, xs, 1e-12)[0] for p, xs in probs[:n_calib]]
    ftol = SLSQP_FTOLS[-1]
    calib = {}
    for ft in SLSQP_FTOLS:
        es = [_slsqp(p, xs, ft)[0] for p, xs in probs[:n_calib]]
        dev = max(abs(es[i].f - tight[i].f) for i in range(len(es)))
        viol = max(e.violation() for e in es)
        calib[f"{ft:g}"] = dev
        if dev <= ACCURACY_COST and viol <= ACCURACY_VIOLATION:
            ftol = ft
            break
    # Timed runs, interleaved per problem so a change of machine load hits both alike.
    # Ours as in the planner: the quasi-Newton correction B carried from pose k - 1.
    # ``ours``: the compiled engine (the default); ``ours_ref``: the reference engine.
    ours, ours_ref, sl = [], [], []
    B = B_ref = None
    for (prob, xs), prob_c in zip(probs, probs_c, strict=True):
        w0, c0 = time.perf_counter(), time.process_time()
        r = solve_sqp(prob_c, xs, ctx.sqp, B0=B)
        ours.append((r, time.perf_counter() - w0, time.process_time() - c0))
        B = r.B
        w0, c0 = time.perf_counter(), time.process_time()
        r = solve_sqp(prob, xs, ctx.sqp, B0=B_ref)
        ours_ref.append((r, time.perf_counter() - w0, time.process_time() - c0))
        B_ref = r.B
        sl.append(_slsqp(prob, xs, ftol))
    tight_all = tight + [_slsqp(p, xs, 1e-12)[0] for p, xs in probs[n_calib:]]
    ref = [best([(ours[i][0].ev.f, ours[i][0].ev.violation()),
                    (tight_all[i].f, tight_all[i].violation())]) for i in range(len(probs))]
    gap_o = np.array([ours[i][0].ev.f - ref[i] for i in range(len(probs))])
    gap_s = np.array([sl[i][0].f - ref[i] for i in range(len(probs))])
    t_o, c_o = np.array([w for _, w, _ in ours]), np.array([c for _, _, c in ours])
    t_s, c_s = np.array([x[1] for x in sl]), np.array([x[2] for x in sl])
    t_r, c_r = np.array([w for _, w, _ in ours_ref]), np.array([c for _, _, c in ours_ref])
    return {
        "ours_reference_ms_median": float(np.median(t_r) * 1e3),
        "ours_reference_cpu_ms_median": float(np.median(c_r) * 1e3),
        "ours_engines_max_x_diff": float(max(np.max(np.abs(a[0].x - b[0].x))
                                             for a, b in zip(ours, ours_ref, strict=True))),
        "ours_ms_median": float(np.median(t_o) * 1e3),
        "ours_cpu_ms_median": float(np.median(c_o) * 1e3),
        "slsqp_ms_median": float(np.median(t_s) * 1e3),
        "slsqp_cpu_ms_median": float(np.median(c_s) * 1e3),
        "speedup": float(np.median(t_s) / np.median(t_o)),
        "speedup_cpu": float(np.median(c_s) / np.median(c_o)),
        "speedup_total_time": float(t_s.sum() / t_o.sum()),
        "slsqp_options": {"ftol": ftol, "maxiter": 200,
                          "calibration_max_cost_change_vs_ftol_1e-12": calib},
        "cost_gap_ours_max": float(np.nanmax(gap_o)),
        "cost_gap_slsqp_max": float(np.nanmax(gap_s)),
        "cost_gap_ours_p95": float(np.nanpercentile(gap_o, 95)),
        "cost_gap_slsqp_p95": float(np.nanpercentile(gap_s, 95)),
        "share_within_1e-8_ours": float(np.mean(gap_o <= ACCURACY_COST)),
        "share_within_1e-8_slsqp": float(np.mean(gap_s <= ACCURACY_COST)),
        "cost_ours_minus_slsqp_tight_max": float(np.max(
            [ours[i][0].ev.f - tight_all[i].f for i in range(len(probs))])),
        "cost_ours_minus_slsqp_tight_median": float(np.median(
            [ours[i][0].ev.f - tight_all[i].f for i in range(len(probs))])),
        "cost_ours_minus_slsqp_max": float(np.max(gap_o - gap_s)),
        "cost_ours_minus_slsqp_median": float(np.median(gap_o - gap_s)),
        "max_violation_ours": float(max(r.ev.violation() for r, _, _ in ours)),
        "max_violation_slsqp": float(max(x[0].violation() for x in sl)),
        "slsqp_iterations_median": float(np.median([x[3] for x in sl])),
        "evaluations_ours_median": float(np.median([r.evaluations for r, _, _ in ours])),
        "iterations_ours_median": float(np.median([r.iterations for r, _, _ in ours])),
        "evaluations_slsqp_median": float(np.median([x[4] for x in sl])),
        "problems": len(probs),
    }


# The graph planner runs with its own defaults (it picks a coarser arm-angle grid and
# window sampling for redundant robots itself).
GRAPH_OPTIONS: dict[str, dict[str, Any]] = {"drawing": {}, "spraying": {}}


def _plan_both(scn: Any, rounds: int, **opts: Any) -> dict[str, list[Any]]:
    """plan() with each engine, ``rounds`` times, interleaved (alternating which goes
    first); per engine a list of (result, wall s, cpu s)."""
    out: dict[str, list[Any]] = {e: [] for e in ENGINES}
    for i in range(rounds):
        for eng in (ENGINES if i % 2 == 0 else ENGINES[::-1]):
            w0, c0 = time.perf_counter(), _cpu()
            r = plan(scn.cell, scn.path, scn.process, planner="optimal",
                     **{**scn.options, **opts, "engine": eng})
            out[eng].append((r, time.perf_counter() - w0, _cpu() - c0))
    return out


def _run(name: str, scn: Any, starts: int, workers: int, n_slsqp: int,
         graph_poses: int, rounds: int = 1) -> dict[str, Any]:
    out: dict[str, Any] = {"poses": len(scn.path)}
    both = _plan_both(scn, rounds, max_starts=starts, workers=workers)
    for eng in ENGINES:
        pre = "" if eng == "compiled" else "reference_"
        runs = both[eng]
        r0 = runs[0][0]
        out[pre + "total_s"] = float(np.median([w for _, w, _ in runs]))
        out[pre + "total_cpu_s"] = float(np.median([c for _, _, c in runs]))
        out[pre + "solve_ms_median"] = float(np.median(
            [r.report.get("solve_ms_median") for r, _, _ in runs]))
        out[pre + "cost"] = r0.report.get("cost") if r0.ok else None
        out[pre + "ok"] = bool(r0.ok)
    res = both["compiled"][0][0]
    ref = both["reference"][0][0]
    out["engines_max_path_diff"] = (float(np.max(np.abs(res.q - ref.q)))
                                    if res.ok and ref.ok and res.q.shape == ref.q.shape
                                    else None)
    out["ok"] = bool(res.ok)
    out["solves"] = res.report.get("solves")
    out["starts_ok"] = sum(1 for s in res.starts if s["ok"])
    out["starts"] = len(res.starts)
    out["timings"] = {k: round(v, 3) for k, v in res.report.get("timings", {}).items()}
    if res.ok:
        dev = np.max(np.abs(res.deviations), axis=0)
        out["max_dev_pos_mm"] = float(np.max(dev[:3]) * 1e3)
        out["max_dev_rpy_deg"] = np.degrees(dev[3:]).round(3).tolist()
        out["min_clearance_mm"] = float(res.report.get("min_clearance", np.nan) * 1e3)
    else:
        out["failure"] = res.failure.to_dict() if res.failure else None
    nb = _plan_both(scn, rounds, max_starts=min(2, starts), workers=workers,
                    collision=False)
    for eng in ENGINES:
        pre = "" if eng == "compiled" else "reference_"
        runs = nb[eng]
        out[pre + "nocollision_total_s"] = float(np.median([w for _, w, _ in runs]))
        out[pre + "nocollision_total_cpu_s"] = float(np.median([c for _, _, c in runs]))
        out[pre + "nocollision_solve_ms_median"] = float(np.median(
            [r.report.get("solve_ms_median") for r, _, _ in runs]))
        out[pre + "nocollision_cost"] = (runs[0][0].report.get("cost") if runs[0][0].ok
                                         else None)
    nc = nb["compiled"][0][0]
    out["nocollision_ok"] = bool(nc.ok)
    Q = res.q if res.ok and len(res.q) else (nc.q if nc.ok else None)
    if Q is not None and n_slsqp > 0:
        out["slsqp"] = _slsqp_compare(scn, Q, n_slsqp)
    if graph_poses:
        # The graph planner samples every tolerance band on a grid at every pose: run it
        # (and ours, for the side by side) on the first ``graph_poses`` poses.
        n_g = min(graph_poses, len(scn.path))
        sub = ManufacturingPath.from_poses(scn.path.poses[:n_g])
        gopts = GRAPH_OPTIONS.get(name, {})
        t0 = time.perf_counter()
        try:
            g = plan(scn.cell, sub, scn.process, planner="graph", **gopts)
            out["graph"] = {"poses": n_g, "ok": bool(g.ok), "time_s": time.perf_counter() - t0,
                            "options": {k: (float(v) if isinstance(v, float) else v)
                                        for k, v in gopts.items()}}
            if g.ok and g.deviations is not None:
                dv = np.max(np.abs(g.deviations), axis=0)
                out["graph"]["max_dev_pos_mm"] = float(np.max(dv[:3]) * 1e3)
                out["graph"]["max_dev_rpy_deg"] = np.degrees(dv[3:]).round(3).tolist()
            elif g.failure is not None:
                out["graph"]["failure"] = {"pose_index": g.failure.pose_index,
                                           "reason": g.failure.reason}
        except Exception as exc:  # report, do not hide: the graph planner is not ours
            out["graph"] = {"poses": n_g, "ok": False,
                            "error": f"{type(exc).__name__}: {exc}",
                            "time_s": time.perf_counter() - t0}
        t0 = time.perf_counter()
        if n_g == len(scn.path):  # the whole path: the main run above is the comparison
            o2, t_o2 = res, out["total_s"]
        else:
            o2 = plan(scn.cell, sub, scn.process, planner="optimal", max_starts=starts,
                      workers=workers, **scn.options)
            t_o2 = time.perf_counter() - t0
        out["optimal_prefix"] = {"poses": n_g, "ok": bool(o2.ok), "time_s": t_o2}
        if o2.ok:
            dv = np.max(np.abs(o2.deviations), axis=0)
            out["optimal_prefix"]["max_dev_pos_mm"] = float(np.max(dv[:3]) * 1e3)
            out["optimal_prefix"]["max_dev_rpy_deg"] = np.degrees(dv[3:]).round(3).tolist()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=1024)
    ap.add_argument("--starts", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--slsqp", type=int, default=100, help="per-pose problems compared")
    ap.add_argument("--graph-poses", type=int, default=1024,
                    help="poses of the graph-planner comparison (0: skip)")
    ap.add_argument("--rounds", type=int, default=1,
                    help="plan() runs per engine (interleaved); medians reported")
    ap.add_argument("--quick", action="store_true",
                    help="256 poses, 2 starts, 100 SLSQP problems, 16 graph poses")
    a = ap.parse_args()
    if a.quick:
        a.poses, a.starts, a.graph_poses = 256, 2, 16
    print(f"machine: {platform.platform()}, {platform.processor() or '?'}, "
          f"cpu_count={os.cpu_count()}, python {platform.python_version()}")
    print(f"poses={a.poses} starts={a.starts} workers={a.workers}")
    # The compiled engine's kernels are loaded (from numba's cache) once per process: pay
    # that before timing, and report it.
    w0, c0 = time.perf_counter(), time.process_time()
    from cellsvc.planning.optimal.kernel import warm_up

    warm_up()
    load = (time.perf_counter() - w0, time.process_time() - c0)
    print(f"compiled kernels loaded in {load[0]:.2f} s (CPU {load[1]:.2f} s), once per process")
    figs: dict[str, Any] = {}
    for name, scn in (("drawing", drawing_scenario(n_poses=a.poses)),
                      ("spraying", spraying_scenario(n_poses=a.poses))):
        r = _run(name, scn, a.starts, a.workers, a.slsqp, a.graph_poses, a.rounds)
        figs[name] = r
        print(f"\n== {name} ({r['poses']} poses) ==")
        print(f"  optimal: ok={r['ok']} starts ok {r['starts_ok']}/{r['starts']}  "
              f"total {r['total_s']:.1f} s  per-pose solve median "
              f"{r['solve_ms_median']:.2f} ms over {r['solves']} solves; timings "
              f"{r['timings']}")
        print(f"  reference engine: ok={r['reference_ok']} total {r['reference_total_s']:.1f} s "
              f"(CPU {r['reference_total_cpu_s']:.1f} s; compiled {r['total_cpu_s']:.1f} s), "
              f"per-pose solve median {r['reference_solve_ms_median']:.2f} ms; (5.37) cost "
              f"compiled {r['cost']} vs reference {r['reference_cost']}; max path difference "
              f"{r['engines_max_path_diff']}")
        if r["ok"]:
            print(f"    used deviation: pos {r['max_dev_pos_mm']:.2e} mm, rpy "
                  f"{r['max_dev_rpy_deg']} deg, min clearance {r['min_clearance_mm']:.1f} mm")
        else:
            print(f"    failure: {r.get('failure')}")
        print(f"  optimal without collision terms: ok={r['nocollision_ok']} total "
              f"{r['nocollision_total_s']:.1f} s, per-pose median "
              f"{r['nocollision_solve_ms_median']:.2f} ms; reference engine total "
              f"{r['reference_nocollision_total_s']:.1f} s, per-pose median "
              f"{r['reference_nocollision_solve_ms_median']:.2f} ms")
        if "slsqp" in r:
            s = r["slsqp"]
            print(f"  per-pose problem, ours vs scipy SLSQP ({s['problems']} problems, no "
                  f"collision rows): {s['ours_ms_median']:.2f} ms vs "
                  f"{s['slsqp_ms_median']:.2f} ms  -> {s['speedup']:.1f}x; cost ours-SLSQP "
                  f"median {s['cost_ours_minus_slsqp_median']:.1e}, max "
                  f"{s['cost_ours_minus_slsqp_max']:.1e}; max violation ours "
                  f"{s['max_violation_ours']:.1e}, SLSQP {s['max_violation_slsqp']:.1e}; "
                  f"problem evaluations per solve (median) ours "
                  f"{s['evaluations_ours_median']:.0f}, SLSQP fun+jac calls "
                  f"{s['evaluations_slsqp_median']:.0f} ({s['slsqp_iterations_median']:.0f} it)"
                  f"; ours on the reference engine {s['ours_reference_ms_median']:.2f} ms")
        if "graph" in r:
            print(f"  graph planner, first {r['graph']['poses']} poses: {r['graph']}")
            print(f"  optimal, same poses: {r['optimal_prefix']}")
    print("\nthesis (i7-8700K): drawing 70 ms/pose, 90 s total; spraying 36 ms/pose, 60 s")
    flat = {"cpu_count": os.cpu_count(), "poses": a.poses, "starts": a.starts,
            "workers": a.workers, "kernel_load_s": round(load[0], 3),
            "load_average_1min": round(os.getloadavg()[0], 2)}
    for name, r in figs.items():
        flat[f"{name}_ok"] = r["ok"]
        flat[f"{name}_total_s"] = round(r["total_s"], 3)
        flat[f"{name}_solve_ms_median"] = r["solve_ms_median"]
        flat[f"{name}_nocollision_solve_ms_median"] = r["nocollision_solve_ms_median"]
        flat[f"{name}_total_cpu_s"] = round(r["total_cpu_s"], 3)
        flat[f"{name}_reference_total_s"] = round(r["reference_total_s"], 3)
        flat[f"{name}_reference_total_cpu_s"] = round(r["reference_total_cpu_s"], 3)
        flat[f"{name}_reference_solve_ms_median"] = r["reference_solve_ms_median"]
        flat[f"{name}_reference_nocollision_solve_ms_median"] = \
            r["reference_nocollision_solve_ms_median"]
        flat[f"{name}_nocollision_total_s"] = round(r["nocollision_total_s"], 3)
        flat[f"{name}_reference_nocollision_total_s"] = round(
            r["reference_nocollision_total_s"], 3)
        flat[f"{name}_cost"] = r["cost"]
        flat[f"{name}_reference_cost"] = r["reference_cost"]
        flat[f"{name}_nocollision_cost"] = r["nocollision_cost"]
        flat[f"{name}_reference_nocollision_cost"] = r["reference_nocollision_cost"]
        flat[f"{name}_engines_max_path_diff"] = r["engines_max_path_diff"]
        if "slsqp" in r:
            flat[f"{name}_slsqp_ms_median"] = round(r["slsqp"]["slsqp_ms_median"], 4)
            sq = r["slsqp"]
            flat[f"{name}_ours_ms_median"] = round(sq["ours_ms_median"], 4)
            flat[f"{name}_ours_reference_ms_median"] = round(sq["ours_reference_ms_median"], 4)
            flat[f"{name}_ours_cpu_ms_median"] = round(sq["ours_cpu_ms_median"], 4)
            flat[f"{name}_slsqp_cpu_ms_median"] = round(sq["slsqp_cpu_ms_median"], 4)
            flat[f"{name}_ours_vs_slsqp_speedup"] = round(sq["speedup"], 2)
            flat[f"{name}_ours_vs_slsqp_speedup_cpu"] = round(sq["speedup_cpu"], 2)
            flat[f"{name}_slsqp_ftol"] = sq["slsqp_options"]["ftol"]
            flat[f"{name}_cost_gap_ours_max"] = sq["cost_gap_ours_max"]
            flat[f"{name}_cost_gap_slsqp_max"] = sq["cost_gap_slsqp_max"]
            flat[f"{name}_share_within_1e-8_ours"] = sq["share_within_1e-8_ours"]
            flat[f"{name}_share_within_1e-8_slsqp"] = sq["share_within_1e-8_slsqp"]
            flat[f"{name}_max_violation_ours"] = sq["max_violation_ours"]
            flat[f"{name}_max_violation_slsqp"] = sq["max_violation_slsqp"]
            flat[f"{name}_evals_per_solve_ours"] = sq["evaluations_ours_median"]
            flat[f"{name}_evals_per_solve_slsqp"] = sq["evaluations_slsqp_median"]
        if r.get("ok"):
            flat[f"{name}_max_dev_rpy_deg"] = r["max_dev_rpy_deg"]
        if "graph" in r:
            flat[f"{name}_graph_ok"] = r["graph"].get("ok")
            flat[f"{name}_graph_time_s"] = round(r["graph"].get("time_s", float("nan")), 3)
            flat[f"{name}_graph_poses"] = r["graph"]["poses"]
            flat[f"{name}_optimal_prefix_time_s"] = round(r["optimal_prefix"]["time_s"], 3)
    print(json.dumps(flat))


if __name__ == "__main__":
    main()
