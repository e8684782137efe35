"""Commissioning results as auditable records, comparable across commissionings.

``commission_record(result)`` turns a ``commission`` job result into, per path, the decision
(``runs as is`` / ``needs TCP`` / ``needs base`` / ``needs TCP or base`` / ``not executable``),
the proposals and their verification by re-planning. ``compare_records(a, b)`` lines two
records up path by path (e.g. this product against the last one commissioned on the cell).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _verified(prop: dict[str, Any] | None) -> dict[int, bool]:
    rows = (prop or {}).get("verified_paths") or []
    return {int(r["path"]): bool(r["executable"]) for r in rows}


def _proposal(prop: dict[str, Any] | None, key: str) -> dict[str, Any] | None:
    if prop is None:
        return None
    ver = _verified(prop)
    return {"found": bool(prop.get("found")), "x": prop.get("x"), key: prop.get(key),
            "verified": bool(ver) and all(ver.values()),
            "verified_paths": len(ver)}


def commission_record(result: dict[str, Any]) -> dict[str, Any]:
    tcp, base = result.get("tcp_proposal"), result.get("base_proposal")
    vt, vb = _verified(tcp), _verified(base)
    paths = []
    for r in result.get("paths") or []:
        i = int(r["path"])
        if r.get("executable"):
            decision = "runs as is"
        else:
            fixes = [n for n, v in (("TCP", vt), ("base", vb)) if v.get(i)]
            decision = ("needs " + " or ".join(fixes)) if fixes else "not executable"
        fail = r.get("failure") or {}
        paths.append({"path": i, "decision": decision,
                      "executable_as_is": bool(r.get("executable")),
                      "n_continuous": r.get("n_continuous"),
                      "min_joint_margin": r.get("min_joint_margin"),
                      "reason": fail.get("reason"), "failed_pose": fail.get("pose_index"),
                      "runs_with_tcp_proposal": vt.get(i), "runs_with_base_proposal": vb.get(i)})
    return {"all_executable": bool(result.get("all_executable")), "paths": paths,
            "tcp_proposal": _proposal(tcp, "tcp"), "base_proposal": _proposal(base, "base")}


def _x_delta(a: dict[str, Any] | None, b: dict[str, Any] | None) -> Any:
    xa, xb = (a or {}).get("x"), (b or {}).get("x")
    if xa is None or xb is None or len(xa) != len(xb):
        return None
    return [round(float(v), 6) for v in np.asarray(xb, float) - np.asarray(xa, float)]


def compare_records(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    pa = {p["path"]: p for p in a["paths"]}
    pb = {p["path"]: p for p in b["paths"]}
    rows = []
    for i in sorted(set(pa) | set(pb)):
        da = (pa.get(i) or {}).get("decision")
        db = (pb.get(i) or {}).get("decision")
        rows.append({"path": i, "a": da, "b": db, "same": da == db})
    same_prop = all(
        ((a[k] or {}).get("found"), (a[k] or {}).get("x")) ==
        ((b[k] or {}).get("found"), (b[k] or {}).get("x"))
        for k in ("tcp_proposal", "base_proposal"))
    return {"paths": rows, "same_decisions": all(r["same"] for r in rows),
            "all_executable": {"a": a["all_executable"], "b": b["all_executable"]},
            "tcp_proposal": {"a": a["tcp_proposal"], "b": b["tcp_proposal"],
                             "x_delta": _x_delta(a["tcp_proposal"], b["tcp_proposal"])},
            "base_proposal": {"a": a["base_proposal"], "b": b["base_proposal"],
                              "x_delta": _x_delta(a["base_proposal"], b["base_proposal"])},
            "same_proposals": same_prop}
