"""Issue 29, finding 1: a tenant cannot make the worker read its file system. Robot files
come from stored resources or the built-in library; a cell ``robot`` naming a path, a URDF
mesh reference (``package://``, ``file://``, a path) and every other field naming a file are
refused at creation and at submission (422 naming the field), a cell stored before the
check fails in the worker without reading the file, and no error echoes input values. The
library (a local user) still loads local files."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from cellsvc.errors import InvalidInput
from cellsvc.files import local_files_allowed, no_local_files
from cellsvc.store import repo
from tests.service.test_api import Api, _make, _problem

SECRET = "TOPSECRET-4c1d"


@pytest.fixture
def api(sqlite_url: str) -> Iterator[Api]:
    yield from _make(sqlite_url, load_app_handlers=True, max_body_bytes=2_000_000)


@pytest.fixture
def secret_files(tmp_path: Path) -> dict[str, Path]:
    j = tmp_path / "secret.json"
    j.write_text(json.dumps({"kind": "dh", "name": "x", "joints": SECRET, "token": SECRET}))
    u = tmp_path / "secret.urdf"
    u.write_text(f"<robot name='{SECRET}'><link name='{SECRET}'/></robot>")
    return {"json": j, "urdf": u}


def _urdf(mesh: str) -> str:
    return ("<robot name='r'><link name='base'><visual><geometry>"
            f"<mesh filename='{mesh}'/></geometry></visual></link><link name='tool0'/>"
            "<joint name='j1' type='revolute'><parent link='base'/><child link='tool0'/>"
            "<axis xyz='0 0 1'/><limit lower='-1' upper='1' velocity='1' effort='1'/>"
            "</joint></robot>")


def _pipeline(cell: dict[str, Any]) -> dict[str, Any]:
    return {"type": "pipeline", "payload": {
        "cell": cell, "path": {"poses": [[[1, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 0.5],
                                          [0, 0, 0, 1]]]}}}


def test_cell_robot_path_refused_at_creation_and_submission(api: Api,
                                                            secret_files: dict[str, Path]
                                                            ) -> None:
    c = api.client
    for f in secret_files.values():
        for rel in (str(f), "../../../../" + str(f).lstrip("/")):
            r = c.post("/v1/cells", json={"name": "c", "body": {"robot": rel}},
                       headers=api.admin)
            p = _problem(r, 422)
            assert p["field"] == "body.robot", p
            assert SECRET not in r.text
            r = c.post("/v1/jobs", json=_pipeline({"robot": rel}), headers=api.admin)
            p = _problem(r, 422)
            assert p["field"].startswith("payload.cell"), p
            assert SECRET not in r.text
    # nothing was stored
    assert c.get("/v1/cells", headers=api.admin).json()["items"] == []
    assert c.get("/v1/jobs", headers=api.admin).json()["items"] == []


@pytest.mark.parametrize("mesh", ["package://kr8/meshes/link1.stl", "file:///etc/passwd",
                                  "/etc/passwd", "../../secret.stl", "meshes/link.dae"])
def test_urdf_mesh_file_references_refused(api: Api, mesh: str) -> None:
    c = api.client
    body = {"kind": "urdf", "name": "r", "urdf": _urdf(mesh), "tip_link": "tool0"}
    p = _problem(c.post("/v1/robots", json={"name": "r", "body": body}, headers=api.admin), 422)
    assert p["field"] in ("body.urdf", "body.urdf.urdf"), p  # (the union tag)
    p = _problem(c.post("/v1/cells", json={"name": "c", "body": {"robot": body}},
                        headers=api.admin), 422)
    assert p["field"].startswith("body.robot"), p
    # the same URDF without the file reference is a robot
    ok = {**body, "urdf": _urdf("x").replace("<visual><geometry><mesh filename='x'/>"
                                            "</geometry></visual>", "")}
    assert c.post("/v1/robots", json={"name": "r", "body": ok},
                  headers=api.admin).status_code == 201


def test_cell_stored_before_the_check_fails_in_the_worker_without_reading(
        api: Api, secret_files: dict[str, Path]) -> None:
    with api.queue.session() as s:  # as an older version stored it: no validation
        cell = repo.create_resource(s, "ws-a", "cell", "old",
                                    {"name": "old", "robot": str(secret_files["json"])})
    job = _pipeline({})
    del job["payload"]["cell"]
    job["resources"] = {"cell": {"kind": "cell", "id": cell["id"]}}
    r = api.client.post("/v1/jobs", json=job, headers=api.admin)
    assert r.status_code == 201, r.text
    api.run_jobs()
    j = api.client.get(f"/v1/jobs/{r.json()['id']}", headers=api.admin).json()
    assert j["state"] == "failed", j
    assert j["error"]["field"] is not None and "robot" in j["error"]["field"], j["error"]
    assert SECRET not in json.dumps(j)


def test_errors_never_echo_input_values(api: Api) -> None:
    c = api.client
    bad = {"robot": {"kind": "dh", "name": "x", "joints": SECRET}}
    for r in (c.post("/v1/cells", json={"name": "c", "body": bad}, headers=api.admin),
              c.post("/v1/jobs", json=_pipeline(bad), headers=api.admin)):
        _problem(r, 422)
        assert SECRET not in r.text
    # worker side: a stored body the model refuses; the job's error carries no input
    with api.queue.session() as s:
        cell = repo.create_resource(s, "ws-a", "cell", "old", {"name": "old", **bad})
    job = _pipeline({})
    del job["payload"]["cell"]
    job["resources"] = {"cell": {"kind": "cell", "id": cell["id"]}}
    jid = c.post("/v1/jobs", json=job, headers=api.admin).json()["id"]
    api.run_jobs()
    j = c.get(f"/v1/jobs/{jid}", headers=api.admin).json()
    assert j["state"] == "failed"
    assert SECRET not in json.dumps(j), j["error"]


def test_library_still_loads_local_files(secret_files: dict[str, Path], tmp_path: Path
                                         ) -> None:
    from cellsvc.geometry import load_pattern
    from cellsvc.model import Cell

    assert local_files_allowed()
    svg = tmp_path / "p.svg"
    svg.write_text("<svg xmlns='http://www.w3.org/2000/svg'><path d='M0 0 L10 0'/></svg>")
    assert load_pattern(str(svg)).segments
    assert Cell(robot=str(secret_files["json"])).robot == str(secret_files["json"])
    with no_local_files():
        assert not local_files_allowed()
        with pytest.raises(InvalidInput) as e:
            load_pattern(str(svg))
        assert e.value.field == "pattern"
        with pytest.raises(InvalidInput) as e:
            Cell(robot=str(secret_files["json"]))
        assert e.value.field == "robot"
    assert local_files_allowed()
