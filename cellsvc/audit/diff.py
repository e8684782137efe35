"""Differences of two plans (pure: no database, no HTTP).

A plan view is a plain dict assembled from a job's stored record (``cellsvc.api.audit``) or
from a ``cellsvc plan`` output folder:

``{"job_id", "summary": <plan summary>, "plan": <PlanResult.to_dict()> | None,
   "cell": <cell body> | None, "programs": {file name: text}, "environment": {...} | None}``

``diff_plans(a, b)`` compares cycle time, poses, planner, tool, the tolerance used per
component (max/mean of |deviation|: x, y, z in mm, rx, ry, rz in deg), joint margins,
clearance, the speed profile (per-move KRL speeds, velocity utilisation) and line diffs of
every program (difflib).
"""

from __future__ import annotations

import difflib
from typing import Any

import numpy as np

COMPONENTS = ("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")
MAX_DIFF_LINES = 400
PROGRAM_SUFFIXES = (".src", ".dat", ".java", ".csv", ".txt")


def is_program(name: str) -> bool:
    return name.lower().endswith(PROGRAM_SUFFIXES)


def _pair(a: Any, b: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"a": a, "b": b, "same": a == b}
    if isinstance(a, int | float) and isinstance(b, int | float) and not isinstance(a, bool):
        out["delta"] = round(float(b) - float(a), 6)
    return out


def tolerance_used(plan: dict[str, Any] | None) -> dict[str, dict[str, float]] | None:
    """max and mean |deviation| per component (mm / deg) of a plan's used deviations."""
    dev = None if plan is None else plan.get("deviations")
    if not dev:
        return None
    d = np.abs(np.asarray(dev, dtype=float))
    if d.ndim != 2 or d.shape[1] < 6:
        return None
    scale = np.array([1e3] * 3 + [np.degrees(1.0)] * 3)
    d = d[:, :6] * scale
    return {c: {"max": round(float(d[:, i].max()), 4), "mean": round(float(d[:, i].mean()), 4)}
            for i, c in enumerate(COMPONENTS)}


def joint_margins(plan: dict[str, Any] | None, summary: dict[str, Any]) -> dict[str, Any]:
    rep = (plan or {}).get("report") or {}
    per = rep.get("joint_margin")
    out: dict[str, Any] = {"min": summary.get("min_joint_margin")}
    if isinstance(per, list) and per and all(isinstance(x, int | float) for x in per):
        out["per_joint"] = [round(float(x), 4) for x in per]
    return out


def clearance(plan: dict[str, Any] | None, summary: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {"min_mm": summary.get("min_clearance_mm")}
    c = None if plan is None else plan.get("clearance")
    names = (plan or {}).get("obstacle_names") or []
    if c:
        arr = np.asarray(c, dtype=float)
        if arr.ndim == 2 and arr.shape[1] == len(names) and arr.size:
            out["per_obstacle_mm"] = {n: round(float(arr[:, i].min()) * 1e3, 2)
                                      for i, n in enumerate(names)}
    return out


def speed_profile(programs: dict[str, str], summary: dict[str, Any]) -> dict[str, Any]:
    """Per-move speeds the controller will see (KRL % of the joint speed), and utilisation."""
    out: dict[str, Any] = {}
    util = summary.get("utilisation") or {}
    if util.get("velocity"):
        out["velocity_utilisation_max"] = round(float(max(util["velocity"])), 4)
    krl = {k: v for k, v in programs.items() if k.lower().endswith((".src", ".dat"))}
    if krl:
        try:
            from postprocessors import parse

            sp = np.asarray(parse("kuka_krl", krl).speeds, dtype=float)
            sp = sp[np.isfinite(sp)]
            if sp.size:
                out["krl_moves"] = int(sp.size)
                out["krl_speed_pct"] = {"min": float(sp.min()), "mean": round(float(sp.mean()), 3),
                                        "max": float(sp.max())}
        except Exception as exc:  # a program we cannot parse is itself a finding
            out["krl_parse_error"] = f"{type(exc).__name__}: {exc}"[:300]
    return out


def tool_of(cell: dict[str, Any] | None) -> dict[str, Any] | None:
    if not isinstance(cell, dict):
        return None
    t = cell.get("tool") or {}
    tcp = t.get("tcp")
    out: dict[str, Any] = {"name": t.get("name"), "controller_index": t.get("controller_index")}
    if tcp is not None:
        H = np.asarray(tcp, dtype=float)
        out["tcp_xyz_mm"] = [round(float(x) * 1e3, 3) for x in H[:3, 3]]
        out["tcp"] = H.round(9).tolist()
    return out


def _changed_keys(a: Any, b: Any, prefix: str = "", depth: int = 0) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict) and depth < 3:
        keys = sorted(set(a) | set(b))
        out: list[str] = []
        for k in keys:
            out += _changed_keys(a.get(k), b.get(k), f"{prefix}{k}.", depth + 1)
        return out
    return [] if a == b else [prefix.rstrip(".")]


def program_diffs(a: dict[str, str], b: dict[str, str], *, context: int = 2
                  ) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name in sorted(set(a) | set(b)):
        if name not in a or name not in b:
            out[name] = {"identical": False, "only_in": "a" if name in a else "b"}
            continue
        if a[name] == b[name]:
            out[name] = {"identical": True}
            continue
        lines = list(difflib.unified_diff(a[name].splitlines(), b[name].splitlines(),
                                          f"a/{name}", f"b/{name}", n=context, lineterm=""))
        changed = sum(1 for ln in lines if ln[:1] in "+-" and not ln.startswith(("+++", "---")))
        out[name] = {"identical": False, "changed_lines": changed,
                     "diff": lines[:MAX_DIFF_LINES], "truncated": len(lines) > MAX_DIFF_LINES}
    return out


def diff_plans(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    sa, sb = a.get("summary") or {}, b.get("summary") or {}
    pa, pb = a.get("plan"), b.get("plan")
    progs_a = {k: v for k, v in (a.get("programs") or {}).items() if is_program(k)}
    progs_b = {k: v for k, v in (b.get("programs") or {}).items() if is_program(k)}
    ta, tb = tolerance_used(pa), tolerance_used(pb)
    tol: dict[str, Any] | None = None
    if ta is not None or tb is not None:
        tol = {c: {"a": (ta or {}).get(c), "b": (tb or {}).get(c)} for c in COMPONENTS}
    progs = program_diffs(progs_a, progs_b)
    envs = (a.get("environment") or {}, b.get("environment") or {})
    return {
        "a": a.get("job_id"), "b": b.get("job_id"),
        "plan_hash": _pair(sa.get("plan_hash"), sb.get("plan_hash")),
        "plan_ok": _pair(sa.get("plan_ok"), sb.get("plan_ok")),
        "cycle_time_s": _pair(sa.get("cycle_time_s"), sb.get("cycle_time_s")),
        "poses": _pair(sa.get("poses"), sb.get("poses")),
        "segments": _pair(sa.get("segments"), sb.get("segments")),
        "planner": _pair(sa.get("planner"), sb.get("planner")),
        "robot": _pair(sa.get("robot"), sb.get("robot")),
        "tool": _pair(tool_of(a.get("cell")), tool_of(b.get("cell"))),
        "cell_changes": _changed_keys(a.get("cell"), b.get("cell")),
        "tolerance_used": tol,
        "max_position_deviation_mm": _pair(sa.get("max_position_deviation_mm"),
                                           sb.get("max_position_deviation_mm")),
        "max_orientation_deviation_deg": _pair(sa.get("max_orientation_deviation_deg"),
                                               sb.get("max_orientation_deviation_deg")),
        "joint_margins": {"a": joint_margins(pa, sa), "b": joint_margins(pb, sb)},
        "clearance": {"a": clearance(pa, sa), "b": clearance(pb, sb)},
        "speed_profile": {"a": speed_profile(progs_a, sa), "b": speed_profile(progs_b, sb)},
        "failure": _pair(sa.get("failure"), sb.get("failure")),
        "software": _pair(envs[0].get("cellsvc"), envs[1].get("cellsvc")),
        "programs": progs,
        "programs_identical": bool(progs) and all(p["identical"] for p in progs.values()),
    }


def side_by_side_html(a: dict[str, Any], b: dict[str, Any], d: dict[str, Any]) -> str:
    """The diff as one HTML page: a figure table, then each changed program side by side."""
    import html

    rows = []
    for key in ("plan_hash", "cycle_time_s", "poses", "planner", "robot",
                "max_position_deviation_mm", "max_orientation_deviation_deg", "software"):
        v = d[key]
        rows.append(f"<tr{'' if v['same'] else ' class=diff'}><th>{key}</th>"
                    f"<td>{html.escape(str(v['a']))}</td><td>{html.escape(str(v['b']))}</td></tr>")
    ta, tb = d["tool"]["a"] or {}, d["tool"]["b"] or {}
    rows.append(f"<tr{'' if d['tool']['same'] else ' class=diff'}><th>tool</th>"
                f"<td>{html.escape(str(ta.get('name')))} {ta.get('tcp_xyz_mm')}</td>"
                f"<td>{html.escape(str(tb.get('name')))} {tb.get('tcp_xyz_mm')}</td></tr>")
    rows.append(f"<tr><th>min joint margin</th><td>{d['joint_margins']['a'].get('min')}</td>"
                f"<td>{d['joint_margins']['b'].get('min')}</td></tr>")
    rows.append(f"<tr><th>min clearance mm</th><td>{d['clearance']['a'].get('min_mm')}</td>"
                f"<td>{d['clearance']['b'].get('min_mm')}</td></tr>")
    if d["tolerance_used"]:
        for c, v in d["tolerance_used"].items():
            rows.append(f"<tr><th>tolerance used {c} (max/mean)</th>"
                        f"<td>{_mm(v['a'])}</td><td>{_mm(v['b'])}</td></tr>")
    parts = [f"<h1>Plan diff {html.escape(str(d['a']))} ↔ {html.escape(str(d['b']))}</h1>",
             "<table class=figs><tr><th></th><th>a</th><th>b</th></tr>", *rows, "</table>"]
    pa, pb = a.get("programs") or {}, b.get("programs") or {}
    for name, p in d["programs"].items():
        if p["identical"]:
            parts.append(f"<p>{html.escape(name)}: identical</p>")
        elif "only_in" in p:
            parts.append(f"<p>{html.escape(name)}: only in {p['only_in']}</p>")
        else:
            parts.append(f"<h2>{html.escape(name)}</h2>")
            parts.append(_side_by_side(pa[name].splitlines(), pb[name].splitlines()))
    style = ("body{font-family:sans-serif} table.figs td,table.figs th{padding:2px 8px;"
             "text-align:left} tr.diff{background:#fed} .diff_add{background:#cfc}"
             ".diff_chg{background:#ffa}.diff_sub{background:#fcc} td{font-family:monospace}")
    return (f"<!doctype html><html><head><meta charset=utf-8><title>plan diff</title>"
            f"<style>{style}</style></head><body>{''.join(parts)}</body></html>")


def _side_by_side(la: list[str], lb: list[str], context: int = 2,
                  max_rows: int = MAX_DIFF_LINES) -> str:
    """Changed hunks as a two-column table. difflib.HtmlDiff's intra-line matching is
    quadratic on long programs; the line opcodes of SequenceMatcher are not."""
    import html

    rows: list[str] = []
    for group in difflib.SequenceMatcher(None, la, lb, autojunk=False).get_grouped_opcodes(
            context):
        rows.append("<tr><td colspan=4 class=hunk>…</td></tr>")
        for tag, i1, i2, j1, j2 in group:
            n = max(i2 - i1, j2 - j1)
            for k in range(n):
                ia, jb = i1 + k, j1 + k
                left = la[ia] if ia < i2 else ""
                right = lb[jb] if jb < j2 else ""
                cls = {"equal": "", "replace": "diff_chg", "delete": "diff_sub",
                       "insert": "diff_add"}[tag]
                rows.append(f"<tr class='{cls}'><td>{ia + 1 if ia < i2 else ''}</td>"
                            f"<td>{html.escape(left)}</td><td>{jb + 1 if jb < j2 else ''}</td>"
                            f"<td>{html.escape(right)}</td></tr>")
                if len(rows) >= max_rows:
                    rows.append("<tr><td colspan=4>(truncated)</td></tr>")
                    return "<table class=sbs>" + "".join(rows) + "</table>"
    return "<table class=sbs>" + "".join(rows) + "</table>"


def _mm(v: dict[str, float] | None) -> str:
    return "—" if not v else f"{v['max']} / {v['mean']}"
