"""Commissioning records: the per-path decision follows from the as-is plan and the verified
proposals, and two commissionings line up path by path."""

from __future__ import annotations

from typing import Any

from cellsvc.audit.commission import commission_record, compare_records


def _result(executable: list[bool], tcp_ok: list[bool] | None, base_ok: list[bool] | None,
            tcp_x: list[float] | None = None) -> dict[str, Any]:
    def prop(ok: list[bool] | None, key: str, x: list[float] | None) -> dict[str, Any] | None:
        if ok is None:
            return None
        return {"found": all(ok), "x": x or [0.0, 0.1], key: [[1.0]],
                "verified_paths": [{"path": i, "executable": v} for i, v in enumerate(ok)]}

    return {"all_executable": all(executable),
            "paths": [{"path": i, "executable": e, "n_continuous": int(e), "min_joint_margin":
                       0.1 if e else None,
                       "failure": None if e else {"pose_index": 3, "reason": "reach"}}
                      for i, e in enumerate(executable)],
            "tcp_proposal": prop(tcp_ok, "tcp", tcp_x),
            "base_proposal": prop(base_ok, "base", None)}


def test_decisions_per_path() -> None:
    rec = commission_record(_result([True, False, False, False], [True, True, False, False],
                                    [True, True, True, False]))
    assert [p["decision"] for p in rec["paths"]] == [
        "runs as is", "needs TCP or base", "needs base", "not executable"]
    assert rec["paths"][1]["reason"] == "reach" and rec["paths"][1]["failed_pose"] == 3
    assert rec["tcp_proposal"]["verified"] is False and rec["base_proposal"]["verified_paths"] == 4
    ok = commission_record(_result([True, True], None, None))
    assert [p["decision"] for p in ok["paths"]] == ["runs as is"] * 2
    assert ok["tcp_proposal"] is None and ok["all_executable"]


def test_compare_two_commissionings() -> None:
    a = commission_record(_result([True, False], [True, True], None, tcp_x=[0.0, 0.1]))
    b = commission_record(_result([True, True], [True, True], None, tcp_x=[0.0, 0.15]))
    d = compare_records(a, b)
    assert d["paths"][0]["same"] and not d["paths"][1]["same"]
    assert d["paths"][1]["a"] == "needs TCP" and d["paths"][1]["b"] == "runs as is"
    assert not d["same_decisions"] and not d["same_proposals"]
    assert d["tcp_proposal"]["x_delta"] == [0.0, 0.05]
    assert compare_records(a, a)["same_decisions"] and compare_records(a, a)["same_proposals"]
