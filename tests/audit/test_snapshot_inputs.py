"""The snapshot's merged inputs are what the handlers resolve (cellsvc.jobs._resolve), for
every kind of role: a rerun replans from them, so they must not drift apart."""

from __future__ import annotations

from typing import Any

from cellsvc.audit.snapshot import environment, merge_resources
from cellsvc.jobs import _resolve


class _Ctx:
    """The part of the job context _resolve uses, over already-loaded resources."""

    def __init__(self, resources: dict[str, dict[str, Any]]) -> None:
        self._res = resources
        self.resources = {k: {"kind": v["kind"], "id": v["id"], "version": v["version"]}
                          for k, v in resources.items() if not k.startswith("payload.")}

    def load_resource(self, kind: str, rid: str, version: int | None = None) -> dict[str, Any]:
        return next(r for r in self._res.values() if (r["kind"], r["id"]) == (kind, rid))


def _res(kind: str, rid: str, body: dict[str, Any]) -> dict[str, Any]:
    return {"kind": kind, "id": rid, "version": 3, "name": rid, "body": body}


def test_merge_equals_the_handlers_resolver() -> None:
    cases = [
        ({"name": "P", "pattern": {"generate": "star"}, "seed": 4},
         {"cell": _res("cell", "c1", {"robot": "kuka_kr8_r1620", "name": "a"}),
          "workpiece": _res("workpiece", "w1", {"artifact": "ab" * 32, "file_type": "stl",
                                                "units": "mm", "stats": {"faces": 9}})}),
        ({"budget": 8, "cell": {"robot": "kuka_kr8_r1620", "name": "inline wins"}},
         {"cell": _res("cell", "c1", {"robot": "kuka_kr8_r1620", "name": "stored"}),
          **{f"paths.{i}": _res("path", f"p{i}", {"poses": [i]}) for i in (2, 0, 10, 1)}}),
        ({"name": "Q", "resources": {"x": 1}}, {"path": _res("path", "p", {"poses": []})}),
    ]
    for payload, resources in cases:
        expected, _ = _resolve(_Ctx(resources), payload)
        assert merge_resources(payload, resources) == expected


def test_environment_names_the_numerical_libraries() -> None:
    env = environment()
    for lib in ("numpy", "scipy", "pin", "toppra", "ruckig", "coal"):
        assert env["libraries"][lib], lib
    env["libraries"]["numpy"] = "changed"
    assert environment()["libraries"]["numpy"] != "changed"  # callers get a copy
