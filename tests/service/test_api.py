"""HTTP API through FastAPI's TestClient on a real SQLite database (PostgreSQL for a
smoke subset): auth and scopes, workspace isolation, versioned resources and validation,
problem+json (never 500 on bad input), size limits, uploads, pagination, idempotency,
artifact download, cancel, metrics."""

from __future__ import annotations

import io
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import trimesh
from fastapi.testclient import TestClient

from cellsvc.api.app import create_app
from cellsvc.queue.core import Queue
from cellsvc.queue.worker import Worker
from cellsvc.store import repo
from cellsvc.store.migrate import NotMigrated
from tests.service.helpers import settings

PROBLEM = "application/problem+json"


@dataclass
class Api:
    client: TestClient
    queue: Queue
    admin: dict[str, str]
    reader: dict[str, str]
    other: dict[str, str]

    def run_jobs(self) -> None:
        Worker(self.queue, worker_id="api-test").run(threading.Event(), exit_when_idle=True)


def _hdr(t: dict[str, Any]) -> dict[str, str]:
    return {"Authorization": f"Bearer {t['token']}"}


METRICS_TOKEN = "metrics-token-of-the-tests"


def _make(url: str, **kw: Any) -> Iterator[Api]:
    kw.setdefault("metrics_token", METRICS_TOKEN)
    kw.setdefault("metrics_cache_s", 0.0)
    app = create_app(settings(url, **kw))
    q: Queue = app.state.queue
    with q.session() as s:
        admin = repo.create_token(s, "ws-a", ["admin"])
        reader = repo.create_token(s, "ws-a", ["read"])
        other = repo.create_token(s, "ws-b", ["submit"])
    with TestClient(app, raise_server_exceptions=False) as c:
        yield Api(c, q, _hdr(admin), _hdr(reader), _hdr(other))
    q.engine.dispose()


@pytest.fixture
def api(sqlite_url: str) -> Iterator[Api]:
    yield from _make(sqlite_url, max_body_bytes=200_000, max_upload_bytes=300_000)


def _problem(r: Any, status: int) -> dict[str, Any]:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM), r.headers
    body = r.json()
    assert body["status"] == status and body["title"] and body["detail"]
    return body  # type: ignore[no-any-return]


def _cell(**over: Any) -> dict[str, Any]:
    return {"name": "c1", "robot": "kuka_kr8_r1620", **over}


def _path(n: int = 3) -> dict[str, Any]:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.linspace(0, 0.1, n)
    return {"poses": poses.tolist()}


def _stl() -> bytes:
    return trimesh.creation.box(extents=(100.0, 50.0, 20.0)).export(file_type="stl")


# ---------------------------------------------------------------- auth and isolation


def test_auth_and_scopes(api: Api) -> None:
    c = api.client
    assert _problem(c.get("/v1/cells"), 401)["detail"] == "missing bearer token"
    _problem(c.get("/v1/cells", headers={"Authorization": "Bearer nope"}), 401)
    _problem(c.get("/v1/cells", headers={"Authorization": "Basic abc"}), 401)
    assert c.get("/v1/cells", headers=api.reader).status_code == 200
    # read cannot write or submit
    _problem(c.post("/v1/cells", json={"name": "x", "body": _cell()}, headers=api.reader), 403)
    _problem(c.post("/v1/jobs", json={"type": "echo"}, headers=api.reader), 403)
    # only admin creates tokens; a new token works and is bound to the same workspace
    _problem(c.post("/v1/tokens", json={"scopes": ["read"]}, headers=api.other), 403)
    r = c.post("/v1/tokens", json={"scopes": ["read"]}, headers=api.admin)
    assert r.status_code == 201
    who = c.get("/v1/whoami", headers={"Authorization": f"Bearer {r.json()['token']}"}).json()
    assert who["workspace"] == "ws-a" and who["scopes"] == ["read"]
    _problem(c.post("/v1/tokens", json={"scopes": ["root"]}, headers=api.admin), 422)


def test_workspace_isolation_is_404(api: Api) -> None:
    c = api.client
    cell = c.post("/v1/cells", json={"name": "mine", "body": _cell()}, headers=api.admin).json()
    job = c.post("/v1/jobs", json={"type": "artifact", "payload": {}}, headers=api.admin).json()
    api.run_jobs()
    sha = c.get(f"/v1/jobs/{job['id']}/artifacts", headers=api.admin).json()["items"][0][
        "sha256"]
    for path in (f"/v1/cells/{cell['id']}", f"/v1/cells/{cell['id']}/versions",
                 f"/v1/jobs/{job['id']}", f"/v1/jobs/{job['id']}/artifacts",
                 f"/v1/artifacts/{sha}", f"/v1/jobs/{job['id']}/artifacts/main.src",
                 "/v1/cells/does-not-exist"):
        _problem(c.get(path, headers=api.other), 404)
    _problem(c.put(f"/v1/cells/{cell['id']}", json={"name": "x", "body": _cell()},
                   headers=api.other), 404)
    _problem(c.delete(f"/v1/cells/{cell['id']}", headers=api.other), 404)
    _problem(c.post(f"/v1/jobs/{job['id']}/cancel", headers=api.other), 404)
    # referencing another workspace's resource in a job is a 404 naming the field
    body = _problem(c.post("/v1/jobs", json={"type": "echo", "resources": {
        "cell": {"kind": "cell", "id": cell["id"]}}}, headers=api.other), 404)
    assert body["field"] == "resources.cell"
    assert c.get("/v1/cells", headers=api.other).json()["items"] == []
    assert c.get("/v1/jobs", headers=api.other).json()["items"] == []


# ---------------------------------------------------------------- resources


def test_versioned_resources_and_validation(api: Api) -> None:
    c, h = api.client, api.admin
    r = c.post("/v1/tools", json={"name": "spindle", "body": {"name": "t"}}, headers=h)
    assert r.status_code == 201 and r.headers["location"].endswith(r.json()["id"])
    tid = r.json()["id"]
    tcp = np.eye(4)
    tcp[2, 3] = 0.15
    r2 = c.put(f"/v1/tools/{tid}", json={"name": "spindle", "body": {"tcp": tcp.tolist()}},
               headers={**h, "If-Match": '"1"'})
    assert r2.status_code == 200 and r2.json()["version"] == 2
    assert c.get(f"/v1/tools/{tid}?version=1", headers=h).json()["body"]["tcp"] == \
        np.eye(4).tolist()
    assert c.get(f"/v1/tools/{tid}", headers=h).json()["body"]["tcp"][2][3] == 0.15
    assert [v["version"] for v in c.get(f"/v1/tools/{tid}/versions", headers=h).json()[
        "items"]] == [1, 2]
    _problem(c.put(f"/v1/tools/{tid}", json={"name": "x", "body": {}},
                   headers={**h, "If-Match": '"1"'}), 409)
    _problem(c.get(f"/v1/tools/{tid}?version=9", headers=h), 404)
    # Validation names the field.
    bad = np.eye(4)
    bad[0, 1] = 0.5
    body = _problem(c.post("/v1/cells", json={"name": "c", "body": _cell(base=bad.tolist())},
                           headers=h), 422)
    assert body["field"] == "body.base" and "errors" in body
    body = _problem(c.post("/v1/robots", json={"name": "r", "body": {
        "kind": "dh", "name": "r", "joints": [{"d": 0, "a": 0, "alpha": 0, "q_min": 1,
                                               "q_max": -1, "v_max": 1}]}}, headers=h), 422)
    assert body["field"].startswith("body.dh.joints.0")
    # Delete is soft: gone from reads, still in old versions' audits (via load_resource).
    assert c.delete(f"/v1/tools/{tid}", headers=h).status_code == 204
    _problem(c.get(f"/v1/tools/{tid}", headers=h), 404)
    assert c.get(f"/v1/tools/{tid}?version=1", headers=h).status_code == 200


def test_robots_builtin_library_is_read_only(api: Api) -> None:
    c, h = api.client, api.admin
    items = c.get("/v1/robots", headers=h).json()["items"]
    names = {i["name"] for i in items if i["builtin"]}
    assert "kuka_kr8_r1620" in names
    assert c.get("/v1/robots/builtin:kuka_kr8_r1620", headers=h).json()["body"]["kind"] == \
        "builtin"
    _problem(c.put("/v1/robots/builtin:kuka_kr8_r1620", json={"name": "x", "body": {
        "kind": "builtin", "name": "x"}}, headers=h), 405)
    _problem(c.delete("/v1/robots/builtin:kuka_kr8_r1620", headers=h), 405)


def test_pagination_and_filters(api: Api) -> None:
    c, h = api.client, api.admin
    made = {c.post("/v1/paths", json={"name": f"p{i}", "body": _path()}, headers=h).json()["id"]
            for i in range(5)}
    seen: list[str] = []
    cursor = None
    while True:
        r = c.get("/v1/paths", params={"limit": 2, **({"cursor": cursor} if cursor else {})},
                  headers=h).json()
        seen += [i["id"] for i in r["items"]]
        assert len(r["items"]) <= 2
        cursor = r["next_cursor"]
        if not cursor:
            break
    assert len(seen) == 5 and set(seen) == made
    assert [i["name"] for i in c.get("/v1/paths?name=p3", headers=h).json()["items"]] == ["p3"]
    _problem(c.get("/v1/paths?cursor=%%%", headers=h), 422)
    _problem(c.get("/v1/paths?limit=0", headers=h), 422)
    for i in range(3):
        c.post("/v1/jobs", json={"type": "echo", "payload": {"i": i}}, headers=h)
    c.post("/v1/jobs", json={"type": "fail", "payload": {"kind": "invalid"}}, headers=h)
    api.run_jobs()
    assert len(c.get("/v1/jobs?state=succeeded", headers=h).json()["items"]) == 3
    failed = c.get("/v1/jobs?state=failed&type=fail", headers=h).json()["items"]
    assert len(failed) == 1 and failed[0]["error"]["type"] == "InvalidInput"
    page = c.get("/v1/jobs?limit=3", headers=h).json()
    rest = c.get(f"/v1/jobs?limit=3&cursor={page['next_cursor']}", headers=h).json()
    assert len(page["items"]) == 3 and len(rest["items"]) == 1 and rest["next_cursor"] is None
    _problem(c.get("/v1/jobs?state=bogus", headers=h), 422)


# ---------------------------------------------------------------- jobs


def test_idempotency_key(api: Api) -> None:
    c, h = api.client, api.admin
    body = {"type": "echo", "payload": {"x": 1}}
    r1 = c.post("/v1/jobs", json=body, headers={**h, "Idempotency-Key": "abc"})
    r2 = c.post("/v1/jobs", json=body, headers={**h, "Idempotency-Key": "abc"})
    assert (r1.status_code, r2.status_code) == (201, 200)
    assert r1.json()["id"] == r2.json()["id"]
    p = _problem(c.post("/v1/jobs", json={**body, "payload": {"x": 2}},
                        headers={**h, "Idempotency-Key": "abc"}), 409)
    assert p["field"] == "Idempotency-Key"
    # Another workspace may use the same key independently.
    assert c.post("/v1/jobs", json=body, headers={**api.other, "Idempotency-Key": "abc"}
                  ).status_code == 201


def test_job_lifecycle_cancel_and_artifact_download(api: Api) -> None:
    c, h = api.client, api.admin
    j = c.post("/v1/jobs", json={"type": "artifact", "payload": {
        "name": "prog.src", "text": "DEF prog()\nEND\n"}}, headers=h).json()
    assert j["state"] == "queued"
    queued = c.post("/v1/jobs", json={"type": "sleep", "payload": {"seconds": 5}},
                    headers=h).json()
    r = c.post(f"/v1/jobs/{queued['id']}/cancel", headers=h)
    assert r.status_code == 202 and r.json()["state"] == "cancelled"
    api.run_jobs()
    d = c.get(f"/v1/jobs/{j['id']}", headers=h).json()
    assert d["state"] == "succeeded" and d["progress"] == 1.0
    arts = c.get(f"/v1/jobs/{j['id']}/artifacts", headers=h).json()["items"]
    assert [a["name"] for a in arts] == ["prog.src"]
    dl = c.get(arts[0]["url"], headers=h)
    assert dl.status_code == 200 and dl.content == b"DEF prog()\nEND\n"
    assert dl.headers["content-type"].startswith("text/plain")
    assert 'filename="prog.src"' in dl.headers["content-disposition"]
    by_name = c.get(f"/v1/jobs/{j['id']}/artifacts/prog.src", headers=h)
    assert by_name.content == dl.content
    _problem(c.get(f"/v1/jobs/{j['id']}/artifacts/other.src", headers=h), 404)
    # retry a cancelled job, unknown type, bad payload
    assert c.post(f"/v1/jobs/{queued['id']}/retry", headers=h).json()["state"] == "queued"
    _problem(c.post(f"/v1/jobs/{j['id']}/retry", headers=h), 409)
    assert _problem(c.post("/v1/jobs", json={"type": "nope"}, headers=h), 422)["field"] == "type"


def test_metrics_healthz_openapi(api: Api) -> None:
    c, h = api.client, api.admin
    c.post("/v1/jobs", json={"type": "echo"}, headers=h)
    api.run_jobs()
    c.post("/v1/jobs", json={"type": "echo"}, headers=h)
    assert c.get("/healthz").json()["status"] == "ok"
    assert c.get("/metrics").status_code == 401  # the scraper's token, not an API token
    assert c.get("/metrics", headers=h).status_code == 401
    m = c.get("/metrics", headers={"Authorization": f"Bearer {METRICS_TOKEN}"})
    assert m.headers["content-type"].startswith("text/plain")
    assert 'cellsvc_jobs{state="succeeded",type="echo"} 1' in m.text
    assert 'cellsvc_jobs{state="queued",type="echo"} 1' in m.text
    assert 'cellsvc_job_duration_seconds_count{type="echo"} 1' in m.text
    assert "cellsvc_queue_depth 1" in m.text
    paths = c.get("/v1/openapi.json").json()["paths"]
    assert "/v1/jobs" in paths and "/v1/workpieces" in paths


# ---------------------------------------------------------------- uploads and limits


def test_mesh_upload(api: Api) -> None:
    c, h = api.client, api.admin
    r = c.post("/v1/workpieces", files={"file": ("part.stl", _stl(), "model/stl")},
               data={"name": "part", "units": "mm"}, headers=h)
    assert r.status_code == 201, r.text
    b = r.json()["body"]
    assert b["stats"]["faces"] == 12 and b["stats"]["watertight"]
    assert np.allclose(b["stats"]["extent_m"], [0.1, 0.05, 0.02])
    dl = c.get(f"/v1/artifacts/{b['artifact']}", headers=h)
    assert dl.content == _stl() and dl.headers["content-type"] == "model/stl"
    obj = trimesh.creation.icosphere(1).export(file_type="obj").encode()
    r = c.put(f"/v1/workpieces/{r.json()['id']}", files={"file": ("s.obj", obj)},
              data={"units": "m"}, headers=h)
    assert r.status_code == 200 and r.json()["version"] == 2
    assert r.json()["body"]["stats"]["faces"] == 80
    for ext in ("ply", "glb"):
        data = trimesh.creation.box(extents=(1.0, 2.0, 3.0)).export(file_type=ext)
        r = c.post("/v1/workpieces", files={"file": (f"b.{ext}", data)},
                   data={"name": ext, "units": "m"}, headers=h)
        assert r.status_code == 201, r.text
        assert r.json()["body"]["stats"]["faces"] == 12
        assert np.allclose(sorted(r.json()["body"]["stats"]["extent_m"]), [1.0, 2.0, 3.0])
    _problem(c.post("/v1/workpieces", files={"file": ("x.stl", b"solid garbage\nnonsense")},
                    data={"name": "x"}, headers=h), 422)
    _problem(c.post("/v1/workpieces", files={"file": ("x.exe", b"MZ")}, data={"name": "x"},
                    headers=h), 422)
    _problem(c.post("/v1/workpieces", files={"file": ("x.stl", _stl())},
                    data={"name": "x", "units": "furlong"}, headers=h), 422)
    _problem(c.post("/v1/workpieces", data={"name": "x"}, headers=h), 422)


def test_body_and_upload_limits(api: Api) -> None:
    c, h = api.client, api.admin
    big = {"type": "echo", "payload": {"blob": "x" * 250_000}}
    p = _problem(c.post("/v1/jobs", json=big, headers=h), 413)
    assert p["limit_bytes"] == 200_000
    # Upload limit (300 kB) is separate from the JSON limit: 250 kB mesh is accepted ...
    mesh = trimesh.creation.icosphere(4).export(file_type="stl")  # ~250 kB binary STL
    assert 200_000 < len(mesh) < 300_000
    assert c.post("/v1/workpieces", files={"file": ("s.stl", mesh)}, data={"name": "s"},
                  headers=h).status_code == 201
    # ... and a larger one is refused, also when streamed without a Content-Length.
    huge = trimesh.creation.icosphere(5).export(file_type="stl")
    _problem(c.post("/v1/workpieces", files={"file": ("s.stl", huge)}, data={"name": "s"},
                    headers=h), 413)

    def gen() -> Iterator[bytes]:
        for _ in range(30):
            yield b"x" * 10_000

    _problem(c.post("/v1/jobs", content=gen(), headers={**h, "content-type": "application/json"}),
             413)


MALFORMED: list[tuple[str, str, Any]] = [
    ("POST", "/v1/jobs", b"{not json"),
    ("POST", "/v1/jobs", b"[]"),
    ("POST", "/v1/jobs", b"null"),
    ("POST", "/v1/jobs", {"type": 5}),
    ("POST", "/v1/jobs", {"type": "echo", "payload": [1, 2]}),
    ("POST", "/v1/jobs", {"type": "echo", "priority": "high"}),
    ("POST", "/v1/jobs", {"type": "echo", "resources": {"c": {"kind": "alien", "id": "x"}}}),
    ("POST", "/v1/jobs", {"type": "echo", "payload": {"c": {"$ref": {"kind": 1}}}}),
    ("POST", "/v1/jobs", {"type": "echo", "unknown": 1}),
    ("POST", "/v1/jobs", {"type": "x" * 1000}),
    ("POST", "/v1/cells", {"name": "c", "body": {"robot": "kr8", "base": [[1, 2], [3]]}}),
    ("POST", "/v1/cells", {"name": "c", "body": {"robot": "kr8", "base": "eye"}}),
    ("POST", "/v1/cells", {"name": "c", "body": {"robot": "kr8", "obstacles": [{"x": 1}]}}),
    ("POST", "/v1/cells", {"name": "", "body": {}}),
    ("POST", "/v1/cells", {"name": "c", "body": None}),
    ("POST", "/v1/paths", {"name": "p", "body": {"poses": [[[float("1e400")] * 4] * 4]}}),
    ("POST", "/v1/paths", {"name": "p", "body": {"poses": []}}),
    ("POST", "/v1/paths", {"name": "p", "body": {"poses": [np.eye(4).tolist()],
                                                 "segments": [{"start": 5, "stop": 2}]}}),
    ("POST", "/v1/tools", {"name": "t", "body": {"tcp": [[0] * 4] * 4}}),
    ("POST", "/v1/robots", {"name": "r", "body": {"kind": "urdf", "name": "r"}}),
    ("POST", "/v1/processes", {"name": "p", "body": {"tolerances": 3}}),
    ("PUT", "/v1/cells/nope", {"name": "c", "body": {}}),
    ("POST", "/v1/tokens", {"scopes": []}),
    ("GET", "/v1/jobs?limit=abc", None),
    ("GET", "/v1/cells/x?version=-1", None),
]


@pytest.mark.parametrize(("method", "path", "body"), MALFORMED,
                         ids=[f"{m}-{i}" for i, (m, _, _) in enumerate(MALFORMED)])
def test_malformed_requests_are_problems_not_500(api: Api, method: str, path: str,
                                                 body: Any) -> None:
    kw: dict[str, Any] = {}
    if isinstance(body, bytes):
        kw = {"content": body, "headers": {**api.admin, "content-type": "application/json"}}
    elif body is not None:
        import json

        kw = {"content": json.dumps(body).encode(), "headers": {
            **api.admin, "content-type": "application/json"}}
    else:
        kw = {"headers": api.admin}
    r = api.client.request(method, path, **kw)
    assert 400 <= r.status_code < 500, (r.status_code, r.text)
    assert r.headers["content-type"].startswith(PROBLEM)


def test_unmigrated_database_is_refused(tmp_path: Any) -> None:
    with pytest.raises(NotMigrated) as ei:
        create_app(settings(f"sqlite:///{tmp_path / 'empty.db'}"))
    assert "cellsvc db upgrade" in ei.value.message


@pytest.mark.postgres
def test_api_smoke_on_postgres(pg_url: str) -> None:
    for a in _make(pg_url):
        c, h = a.client, a.admin
        cell = c.post("/v1/cells", json={"name": "c", "body": _cell()}, headers=h).json()
        _problem(c.get(f"/v1/cells/{cell['id']}", headers=a.other), 404)
        j = c.post("/v1/jobs", json={"type": "echo", "payload": {"a": 1}, "resources": {
            "cell": {"kind": "cell", "id": cell["id"]}}},
            headers={**h, "Idempotency-Key": "k"}).json()
        assert j["resources"]["cell"]["version"] == 1
        a.run_jobs()
        assert c.get(f"/v1/jobs/{j['id']}", headers=h).json()["result"]["a"] == 1
        assert c.post("/v1/workpieces", files={"file": ("b.stl", _stl())},
                      data={"name": "b"}, headers=h).status_code == 201
        _ = io


def test_cell_with_unknown_robot_or_wrong_home_is_422_naming_the_field(api: Api) -> None:
    c, h = api.client, api.admin
    body = _problem(c.post("/v1/cells", json={"name": "c", "body": _cell(
        robot="kuka_kr10_r1100")}, headers=h), 422)
    assert body["field"] == "body.robot" and "kuka_kr8_r1620" in body["detail"]
    body = _problem(c.post("/v1/cells", json={"name": "c", "body": _cell(
        home=[0.0] * 7)}, headers=h), 422)
    assert body["field"] == "body.home" and "6 axes" in body["detail"]
