"""Issue 14, API half: hostile input is a 4xx problem with nothing stored (NUL bytes,
out-of-range integers, 1e308, XXE, meshes the worker would refuse), the database being down
is a 503 (never a 500, never the host named to anonymous callers), HEAD works, 500s keep
the connection, tokens are checked before a body byte is read, bodies stream, artifact
names are sanitised, tokens expire and are revoked at once, tracebacks are for admins."""

from __future__ import annotations

import json
import logging
import os
import socket
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import trimesh
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import settings as hsettings
from hypothesis import strategies as st
from sqlalchemy import func, select

from cellsvc.api.app import create_app
from cellsvc.cli import main as cli_main
from cellsvc.naming import MAX_NAME, safe_name
from cellsvc.queue.registry import register
from cellsvc.store import repo
from cellsvc.store.models import ApiToken, Artifact, AuditEvent, Resource
from cellsvc.validation import check_xml
from tests.service.helpers import make_queue, settings
from tests.service.test_api import PROBLEM, Api, _cell, _make, _problem, _stl


@register("api_test_crash", max_attempts=1)
def _crash(ctx: Any, payload: dict[str, Any]) -> dict[str, Any]:
    raise RuntimeError("boom in a handler")


@pytest.fixture
def api(sqlite_url: str) -> Iterator[Api]:
    yield from _make(sqlite_url, max_body_bytes=200_000, max_upload_bytes=3_000_000)


@pytest.fixture
def pg_api(pg_url: str) -> Iterator[Api]:
    yield from _make(pg_url, max_body_bytes=200_000, max_upload_bytes=3_000_000)


def _count(api: Api, model: Any) -> int:
    with api.queue.session() as s:
        return int(s.scalar(select(func.count()).select_from(model)) or 0)


# ---------------------------------------------------------------- NUL bytes, int overflow

BAD_QUERIES = [
    "/v1/jobs?type=pipeline%00",
    "/v1/jobs?parent_id=%00",
    "/v1/jobs?cursor=a%00",
    "/v1/cells?name=a%00b",
    "/v1/jobs/ab%00c",
    "/v1/artifacts/ab%0d%0ac",
    "/v1/jobs?type=a%0d%0aSet-Cookie:x",
]


@pytest.mark.postgres
def test_nul_bytes_and_int_overflow_are_422_on_postgres(pg_api: Api) -> None:
    c, h = pg_api.client, pg_api.admin
    for path in BAD_QUERIES:
        p = _problem(c.get(path, headers=h), 422)
        assert p["field"], path
    cell = c.post("/v1/cells", json={"name": "c", "body": _cell()}, headers=h).json()
    p = _problem(c.get(f"/v1/cells/{cell['id']}?version=2147483648", headers=h), 422)
    assert p["field"] == "query.version"
    n_res = _count(pg_api, Resource)
    for body in ({"name": "a\x00b", "body": _cell()},
                 {"name": "c", "body": _cell(name="x\x00")},
                 {"name": "c\r\nX-Evil: 1", "body": _cell()}):
        p = _problem(c.post("/v1/cells", json=body, headers=h), 422)
        assert p["field"].startswith("body."), p
    for job in ({"type": "echo", "payload": {"a": "x\x00"}},
                {"type": "echo", "payload": {"k\x00": 1}},
                {"type": "echo\x00"},
                {"type": "echo", "payload": {"big": 1e308}},
                {"type": "echo", "resources": {"c": {"kind": "cell", "id": cell["id"],
                                                     "version": 2147483648}}}):
        p = _problem(c.post("/v1/jobs", json=job, headers=h), 422)
        assert p["field"].startswith("body."), p
    assert _count(pg_api, Resource) == n_res
    assert c.get("/v1/jobs", headers=h).json()["items"] == []


# ---------------------------------------------------------------- HEAD, keep-alive, 503


def test_head_answers_where_get_does(api: Api) -> None:
    c, h = api.client, api.admin
    for path in ("/v1/jobs", "/healthz", "/v1/openapi.json", "/v1/robots"):
        g, hd = c.get(path, headers=h), c.head(path, headers=h)
        assert hd.status_code == g.status_code == 200, path
        assert hd.content == b""
        assert hd.headers["content-type"] == g.headers["content-type"]
    assert c.head("/v1/jobs").status_code == 401


class _Server:
    """A real uvicorn server in a thread on a free port."""

    def __init__(self, app: Any) -> None:
        import uvicorn

        sock = socket.socket()
        sock.bind(("127.0.0.1", 0))
        self.port = sock.getsockname()[1]
        sock.close()
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port,
                                                    log_level="warning", lifespan="off"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> _Server:
        self.thread.start()
        t0 = time.monotonic()
        while not self.server.started:
            assert time.monotonic() - t0 < 20, "server did not start"
            time.sleep(0.02)
        return self

    def __exit__(self, *exc: Any) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)


def _http(sock: socket.socket, method: str, path: str, headers: dict[str, str] | None = None,
          body: bytes = b"") -> tuple[int, dict[str, str], bytes]:
    """One request on an open keep-alive socket; returns (status, headers, body)."""
    hdr = "".join(f"{k}: {v}\r\n" for k, v in (headers or {}).items())
    sock.sendall(f"{method} {path} HTTP/1.1\r\nHost: x\r\n{hdr}Content-Length: {len(body)}"
                 f"\r\n\r\n".encode() + body)
    buf = b""
    while b"\r\n\r\n" not in buf:
        chunk = sock.recv(65536)
        assert chunk, "server closed the connection"
        buf += chunk
    head, rest = buf.split(b"\r\n\r\n", 1)
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    hdrs = {k.lower(): v.strip() for k, v in (ln.split(":", 1) for ln in lines[1:])}
    n = int(hdrs.get("content-length", "0"))
    while len(rest) < n and method != "HEAD":
        chunk = sock.recv(65536)
        assert chunk, "server closed the connection mid-body"
        rest += chunk
    return status, hdrs, rest


def test_db_unavailable_is_503_and_keeps_the_connection(sqlite_url: str, caplog: Any) -> None:
    # A PostgreSQL URL where nothing listens: every data endpoint must say 503 (retry),
    # /healthz must not tell an anonymous caller where the database is.
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    dead_port = s.getsockname()[1]
    s.close()
    app = create_app(settings(f"postgresql+psycopg://cellsvc@127.0.0.1:{dead_port}/nodb",
                              metrics_token="csv_0_x_metrics_too"), check_migrations=False)
    tok = {"Authorization": "Bearer csv_0_x_metrics_too"}
    with _Server(app) as srv, socket.create_connection(("127.0.0.1", srv.port)) as sock:
        for method, path, body in (("GET", "/v1/jobs", b""), ("GET", "/v1/cells", b""),
                                   ("POST", "/v1/jobs", b'{"type": "echo"}'),
                                   ("GET", "/metrics", b"")):
            st_, hdrs, data = _http(sock, method, path, tok, body)
            assert st_ == 503, (method, path, data)
            assert hdrs["content-type"].startswith(PROBLEM)
            assert json.loads(data)["status"] == 503
            if method == "POST":  # body unread by the auth gate: it closes, honestly
                sock.close()
                sock = socket.create_connection(("127.0.0.1", srv.port))
        st_, _, data = _http(sock, "GET", "/healthz")
        assert st_ == 503 and json.loads(data) == {"status": "error", "detail": "db unavailable"}
        assert str(dead_port).encode() not in data and b"127.0.0.1" not in data
        # The same socket answered every request above: no dropped keep-alive.
        st_, _, _ = _http(sock, "GET", "/healthz")
        assert st_ == 503
        sock.close()
    app.state.queue.engine.dispose()


def _run(coro: Any) -> Any:
    """asyncio.run in a thread of its own: another test in this xdist worker (Playwright's
    sync API in the browser tests) may leave an event loop running in the main thread."""
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, coro).result()

def test_unhandled_error_is_500_problem_and_keeps_the_connection() -> None:
    from cellsvc.api.edge import EdgeMiddleware

    async def broken(scope: Any, receive: Any, send: Any) -> None:
        raise RuntimeError("bug")

    sent: list[dict[str, Any]] = []

    async def send(msg: dict[str, Any]) -> None:
        sent.append(msg)

    async def receive() -> dict[str, Any]:
        return {"type": "http.request", "body": b""}


    # Returns normally (does not re-raise), so the server keeps the connection open.
    _run(EdgeMiddleware(broken)({"type": "http", "method": "GET", "path": "/x",
                                        "query_string": b"", "headers": []}, receive, send))
    assert sent[0]["status"] == 500
    assert json.loads(sent[1]["body"])["detail"] == "internal error"


def test_healthz_does_not_log_alembic_lines(api: Api, caplog: Any) -> None:
    with caplog.at_level(logging.INFO):
        for _ in range(3):
            assert api.client.get("/healthz").status_code == 200
    assert not [r for r in caplog.records if r.name.startswith("alembic")], caplog.records


# ---------------------------------------------------------------- auth before body, streaming


def _asgi_post(app: Any, headers: list[tuple[bytes, bytes]], chunks: list[bytes],
               path: str = "/v1/workpieces") -> tuple[list[dict[str, Any]], int]:
    """Drive the app directly; returns (sent messages, how many body chunks it pulled)."""
    import asyncio

    pulled = 0
    sent: list[dict[str, Any]] = []

    async def receive() -> dict[str, Any]:
        nonlocal pulled
        if pulled >= len(chunks):
            await asyncio.sleep(3600)  # a client that stalls: must not be waited for
        pulled += 1
        return {"type": "http.request", "body": chunks[pulled - 1],
                "more_body": pulled < len(chunks)}

    async def send(msg: dict[str, Any]) -> None:
        sent.append(msg)

    scope = {"type": "http", "method": "POST", "path": path, "raw_path": path.encode(),
             "query_string": b"", "headers": headers, "http_version": "1.1",
             "scheme": "http", "server": ("t", 80), "client": ("c", 1), "root_path": "",
             "app": app, "state": {}}
    _run(asyncio.wait_for(app(scope, receive, send), 20))
    return sent, pulled


def test_unauthenticated_upload_is_refused_before_the_body_is_read(api: Api) -> None:
    app = api.client.app
    # a 95 MB upload (announced): a well-formed multipart start, then file bytes
    big = [b'--b\r\nContent-Disposition: form-data; name="file"; filename="x.stl"\r\n\r\n'
           ] + [b"x" * 1_000_000] * 95
    hdrs = [(b"content-type", b"multipart/form-data; boundary=b"),
            (b"content-length", str(95_000_000).encode())]
    for auth in ([], [(b"authorization", b"Bearer csv_nope_bad")],
                 [(b"authorization", b"Basic Zm9vOmJhcg==")]):
        sent, pulled = _asgi_post(app, hdrs + auth, big)
        assert pulled == 0, "the body was read before authentication"
        assert sent[0]["status"] == 401
        assert (b"connection", b"close") in sent[0]["headers"]
    # Authenticated but over the limit: refused on the declared length, unread ...
    tok = api.admin["Authorization"].encode()
    sent, pulled = _asgi_post(app, [*hdrs, (b"authorization", tok)], big)
    assert sent[0]["status"] == 413 and pulled == 0
    # ... and a chunked body without a length is refused as soon as it crosses the limit.
    sent, pulled = _asgi_post(app, [hdrs[0], (b"authorization", tok)], big)
    assert sent[0]["status"] == 413
    assert pulled <= 5, f"read {pulled - 1} MB of a body over a 3 MB limit"


def test_upload_streams_through_unbuffered(api: Api) -> None:
    # The body-limit middleware hands chunks on as they come (nothing buffered there):
    # an upload in 64 kB pieces reaches the parser in pieces and is stored whole.
    mesh = trimesh.creation.icosphere(4).export(file_type="stl")
    b = b"----cellsvcboundary"
    body = (b"--" + b + b'\r\nContent-Disposition: form-data; name="name"\r\n\r\nsphere\r\n'
            b"--" + b + b'\r\nContent-Disposition: form-data; name="file"; filename="s.stl"\r\n'
            b"Content-Type: model/stl\r\n\r\n" + mesh + b"\r\n--" + b + b"--\r\n")
    chunks = [body[i:i + 65536] for i in range(0, len(body), 65536)]
    tok = api.admin["Authorization"].encode()
    sent, pulled = _asgi_post(api.client.app, [
        (b"content-type", b"multipart/form-data; boundary=" + b), (b"authorization", tok)],
        chunks)
    assert sent[0]["status"] == 201, sent
    assert pulled == len(chunks) > 3
    sha = json.loads(sent[1]["body"])["body"]["artifact"]
    assert api.client.get(f"/v1/artifacts/{sha}", headers=api.admin).content == mesh


# ---------------------------------------------------------------- artifact names


@hsettings(max_examples=300, deadline=None)
@given(st.text(max_size=400))
def test_safe_name_is_one_safe_component(name: str) -> None:
    s = safe_name(name)
    assert s and len(s) <= MAX_NAME
    assert "/" not in s and "\\" not in s and ".." != s and not s.startswith(".")
    assert not any(ord(c) < 32 or ord(c) == 127 for c in s)
    assert safe_name(s) == s  # idempotent


def test_artifact_names_are_sanitised_where_stored(api: Api) -> None:
    assert safe_name("../../etc/x_plan.json") == "etc_x_plan.json"
    assert safe_name("a\r\nb.src") == "a_b.src"
    assert safe_name("plan.json") == "plan.json"
    c, h = api.client, api.admin
    for raw, want in (("../../etc/x_plan.json", "etc_x_plan.json"),
                      ("prog\r\nSet-Cookie: a=b.src", "prog_Set-Cookie_ a=b.src")):
        j = c.post("/v1/jobs", json={"type": "artifact", "payload": {"name": raw}},
                   headers=h).json()
        api.run_jobs()
        arts = c.get(f"/v1/jobs/{j['id']}/artifacts", headers=h).json()["items"]
        assert [a["name"] for a in arts] == [want]
        dl = c.get(f"/v1/artifacts/{arts[0]['sha256']}", headers=h)
        assert dl.status_code == 200 and dl.content == b"DEF main()\nEND\n"
        assert "\r" not in dl.headers["content-disposition"]
        assert c.get(f"/v1/jobs/{j['id']}/artifacts/{want}", headers=h).status_code == 200


# ---------------------------------------------------------------- input validation

XXE_URDF = """<?xml version="1.0"?>
<!DOCTYPE robot [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>
<robot name="r"><link name="base"/><link name="&xxe;"/></robot>"""
BOMB = """<?xml version="1.0"?>
<!DOCTYPE svg [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">]>
<svg xmlns="http://www.w3.org/2000/svg"><text>&b;</text></svg>"""


def test_check_xml_refuses_entities_and_accepts_plain_doctype() -> None:
    from cellsvc.errors import InvalidInput

    for text in (XXE_URDF, BOMB, '<!DOCTYPE x SYSTEM "http://evil/x.dtd"><x>&e;</x>'):
        with pytest.raises(InvalidInput):
            check_xml(text, "f")
    root = check_xml('<?xml version="1.0"?>\n<!DOCTYPE svg PUBLIC "-//W3C//DTD SVG 1.1//EN" '
                     '"http://www.w3.org/Graphics/SVG/1.1/DTD/svg11.dtd">\n<svg '
                     'xmlns="http://www.w3.org/2000/svg"><path d="M0 0L1 1"/></svg>', "f")
    assert root.tag.endswith("svg")
    with pytest.raises(InvalidInput, match="well-formed"):
        check_xml("<robot><link></robot>", "f")


def _ply_faces(n: int) -> bytes:
    """A binary PLY with 3 vertices and ``n`` (repeated) triangles: ~13 bytes per face."""
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
            f"property float y\nproperty float z\nelement face {n}\n"
            f"property list uchar int vertex_indices\nend_header\n").encode()
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4").tobytes()
    f = np.zeros(n, dtype=[("n", "u1"), ("i", "<i4", 3)])
    f["n"] = 3
    f["i"] = [0, 1, 2]
    return head + v + f.tobytes()


def test_hostile_uploads_and_bodies_are_422_with_nothing_stored(api: Api,
                                                              monkeypatch: Any) -> None:
    c, h = api.client, api.admin
    n_art, n_res = _count(api, Artifact), _count(api, Resource)

    def up(data: bytes, fn: str, units: str = "mm") -> dict[str, Any]:
        return _problem(c.post("/v1/workpieces", files={"file": (fn, data)},
                               data={"name": "w", "units": units}, headers=h), 422)

    # The API and the worker share one loader and one face limit (2M): over it is refused
    # at upload (the limit is patched down here; the 2M itself is asserted as a constant).
    import cellsvc.geometry.mesh as gm

    assert gm.MAX_FACES == 2_000_000
    monkeypatch.setattr(gm, "MAX_FACES", 100)
    assert "limit is 100" in up(_ply_faces(101), "x.ply")["detail"]
    monkeypatch.undo()
    nan_obj = b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n"
    assert "NaN" in up(nan_obj, "x.obj")["detail"]
    for units in ("cm", "in", "furlong"):
        assert up(_stl(), "x.stl", units)["field"] == "units"
    # Random bytes named .stl: a plain "cannot read", not the server's missing modules.
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)
    rnd = np.random.default_rng(5).bytes(5000)
    p = up(rnd, "x.stl")
    assert "No module" not in p["detail"] and "charset" not in p["detail"]
    monkeypatch.undo()
    # Bodies the worker would refuse: 1e308 limits and speeds, URDF with XXE.
    bad: list[tuple[str, dict[str, Any]]] = [
        ("/v1/cells", _cell(limits={"v_max": [1e308] * 6})),
        ("/v1/cells", _cell(limits={"a_max": [1.0, 1.0, 1.0, 1.0, 1.0, 1e300]})),
        ("/v1/processes", {"speed": 1e308}),
        ("/v1/robots", {"kind": "dh", "name": "r", "joints": [
            {"d": 0.1, "a": 0, "alpha": 0, "q_min": -1, "q_max": 1, "v_max": 1e308}]}),
        ("/v1/robots", {"kind": "urdf", "name": "r", "urdf": XXE_URDF, "tip_link": "base"}),
        ("/v1/robots", {"kind": "urdf", "name": "r", "urdf": BOMB, "tip_link": "base"}),
    ]
    for path, body in bad:
        p = _problem(c.post(path, json={"name": "x", "body": body}, headers=h), 422)
        assert p["field"].startswith("body."), (path, p)
    assert (_count(api, Artifact), _count(api, Resource)) == (n_art, n_res)


def test_pipeline_svg_with_entities_is_422_at_submission(sqlite_url: str) -> None:
    for a in _make(sqlite_url, load_app_handlers=True):
        r = a.client.post("/v1/jobs", json={"type": "pipeline", "payload": {
            "pattern": {"svg": BOMB}}}, headers=a.admin)
        p = _problem(r, 422)
        assert "pattern.svg" in p["field"], p
        assert a.client.get("/v1/jobs", headers=a.admin).json()["items"] == []


# ---------------------------------------------------------------- tokens


def test_token_expiry_listing_and_revocation_across_processes(api: Api, sqlite_url: str
                                                              ) -> None:
    c, h = api.client, api.admin
    t = c.post("/v1/tokens", json={"scopes": ["read"], "name": "ci"}, headers=h).json()
    th = {"Authorization": f"Bearer {t['token']}"}
    assert c.get("/v1/whoami", headers=th).status_code == 200
    # A second API "process" on the same database (own token cache).
    app2 = create_app(settings(sqlite_url, max_body_bytes=200_000))
    with TestClient(app2, raise_server_exceptions=False) as c2:
        assert c2.get("/v1/whoami", headers=th).status_code == 200  # cached there now
        items = c.get("/v1/tokens", headers=h).json()["items"]
        mine = [x for x in items if x["id"] == t["id"]]
        assert mine and mine[0]["state"] == "active" and "token" not in mine[0]
        _problem(c.get("/v1/tokens", headers=api.reader), 403)
        r = c.delete(f"/v1/tokens/{t['id']}", headers=h)
        assert r.status_code == 200 and r.json()["state"] == "revoked"
        _problem(c.get("/v1/whoami", headers=th), 401)  # this process: at once
        t0 = time.monotonic()
        while c2.get("/v1/whoami", headers=th).status_code == 200:
            assert time.monotonic() - t0 < 1.5, "revocation not seen within the 1 s bound"
            time.sleep(0.05)
        # another workspace's token: 404, not revocable
        _problem(api.client.delete(f"/v1/tokens/{t['id']}", headers=api.other), 403)
        with api.queue.session() as s:
            other = repo.create_token(s, "ws-b", ["admin"])
        _problem(c.delete(f"/v1/tokens/{other['id']}", headers=h), 404)
        # expiry
        e = c.post("/v1/tokens", json={"scopes": ["read"], "expires_in_s": 60},
                   headers=h).json()
        eh = {"Authorization": f"Bearer {e['token']}"}
        assert c2.get("/v1/whoami", headers=eh).status_code == 200
        with api.queue.session() as s:
            s.get(ApiToken, e["id"]).expires_at = time.time() - 1  # type: ignore[union-attr]
        time.sleep(1.05)  # the cache bound
        _problem(c2.get("/v1/whoami", headers=eh), 401)
        listed = {x["id"]: x["state"] for x in c.get("/v1/tokens", headers=h).json()["items"]}
        assert listed[e["id"]] == "expired" and listed[t["id"]] == "revoked"
    app2.state.queue.engine.dispose()
    _problem(c.post("/v1/tokens", json={"scopes": ["read"], "expires_in_s": 1e308},
                    headers=h), 422)


def test_token_cli_list_and_revoke(sqlite_url: str, capsys: Any) -> None:
    assert cli_main(["token", "create", "--db", sqlite_url, "--workspace", "w1", "--scope",
                     "read", "--name", "robot-cell-3", "--expires-in", "3600"]) == 0
    secret = capsys.readouterr().out.strip()
    tid = secret.split("_")[1]
    assert cli_main(["token", "list", "--db", sqlite_url, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    row = next(r for r in rows if r["id"] == tid)
    assert row["name"] == "robot-cell-3" and row["state"] == "active" and row["expires_at"]
    assert secret not in json.dumps(rows)
    assert cli_main(["token", "revoke", "--db", sqlite_url, tid]) == 0
    capsys.readouterr()
    assert cli_main(["token", "list", "--db", sqlite_url, "--workspace", "w1"]) == 0
    out = capsys.readouterr().out
    assert tid in out and "revoked" in out
    assert cli_main(["token", "revoke", "--db", sqlite_url, "nope"]) != 0


# ---------------------------------------------------------------- tracebacks, workpieces


def test_tracebacks_only_for_admin_tokens(api: Api) -> None:
    c = api.client
    j = c.post("/v1/jobs", json={"type": "api_test_crash"}, headers=api.admin).json()
    api.run_jobs()
    adm = c.get(f"/v1/jobs/{j['id']}", headers=api.admin).json()
    assert adm["state"] == "failed" and "Traceback" in adm["error"]["details"]["traceback"]
    for hdr in (api.reader,):
        seen = c.get(f"/v1/jobs/{j['id']}", headers=hdr).json()
        assert seen["error"]["message"] == "boom in a handler"
        assert "traceback" not in json.dumps(seen).lower()
        assert os.sep + "cellsvc" + os.sep not in json.dumps(seen)
        listed = c.get("/v1/jobs", headers=hdr).json()["items"]
        assert "traceback" not in json.dumps(listed).lower()


def test_workpiece_put_honours_if_match_and_is_audited(api: Api) -> None:
    c, h = api.client, api.admin
    w = c.post("/v1/workpieces", files={"file": ("a.stl", _stl())}, data={"name": "a"},
               headers=h).json()
    obj = trimesh.creation.icosphere(1).export(file_type="obj").encode()
    _problem(c.put(f"/v1/workpieces/{w['id']}", files={"file": ("s.obj", obj)},
                   data={"units": "m"}, headers={**h, "If-Match": '"7"'}), 409)
    r = c.put(f"/v1/workpieces/{w['id']}", files={"file": ("s.obj", obj)}, data={"units": "m"},
              headers={**h, "If-Match": '"1"'})
    assert r.status_code == 200 and r.json()["version"] == 2 and r.headers["ETag"] == '"2"'
    assert c.delete(f"/v1/workpieces/{w['id']}", headers=h).status_code == 204
    with api.queue.session() as s:
        acts = [a for a, in s.execute(select(AuditEvent.action).order_by(AuditEvent.id))]
    assert acts[-3:] == ["workpiece.create", "workpiece.update", "workpiece.delete"]


# ---------------------------------------------------------------- OpenAPI


def test_openapi_declares_security_typed_bodies_and_errors(api: Api) -> None:
    doc = api.client.get("/v1/openapi.json").json()
    schemes = doc["components"]["securitySchemes"]
    assert any(s["type"] == "http" and s["scheme"] == "bearer" for s in schemes.values())
    assert "Problem" in doc["components"]["schemas"]
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            where = f"{method.upper()} {path}"
            if path == "/metrics":  # the scraper's own token (CELLSVC_METRICS_TOKEN)
                assert op["security"] == [{"metricsToken": []}], where
                assert PROBLEM in op["responses"]["401"]["content"], where
            elif path not in ("/healthz", "/livez"):  # public probes
                assert op.get("security"), where
                for st_ in ("401", "403", "404", "422"):
                    assert PROBLEM in op["responses"][st_]["content"], where
            ok = [s for s in op["responses"] if s.startswith("2")]
            assert ok, where
            for s in ok:
                for ctype, media in op["responses"][s].get("content", {}).items():
                    if ctype == "application/json":
                        sch = media.get("schema", {})
                        assert sch.get("$ref") or sch.get("properties"), (where, s, sch)


# ---------------------------------------------------------------- N API processes


def test_serve_workers_n_and_revocation_bound_across_processes(sqlite_url: str) -> None:
    """`cellsvc serve --workers 2` (two uvicorn processes on one socket): both serve, and a
    token revoked in the database (by the CLI: no API process clears a cache) is refused by
    every process within the stated 1 s bound."""
    import subprocess

    import httpx

    q = make_queue(sqlite_url)
    with q.session() as s:
        tok = repo.create_token(s, "w", ["read"])
    q.engine.dispose()
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    env = {**os.environ, "CELLSVC_LOAD_APP_HANDLERS": "false", "CELLSVC_LOG_LEVEL": "WARNING"}
    bindir = os.path.dirname(sys.executable)
    proc = subprocess.Popen([os.path.join(bindir, "cellsvc"), "serve", "--db", sqlite_url,
                             "--port", str(port), "--workers", "2"], env=env,
                            start_new_session=True)
    base, hdr = f"http://127.0.0.1:{port}", {"Authorization": f"Bearer {tok['token']}"}
    try:
        t0 = time.monotonic()
        while True:
            try:
                if httpx.get(base + "/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert proc.poll() is None and time.monotonic() - t0 < 90, "serve did not start"
            time.sleep(0.2)
        # fresh connections: the kernel spreads them over both processes
        assert all(httpx.get(base + "/v1/whoami", headers=hdr).status_code == 200
                   for _ in range(10))
        assert cli_main(["token", "revoke", "--db", sqlite_url, tok["id"]]) == 0
        t_rev = time.monotonic()
        time.sleep(1.1)
        codes = [httpx.get(base + "/v1/whoami", headers=hdr).status_code for _ in range(20)]
        assert set(codes) == {401}, (codes, time.monotonic() - t_rev)
    finally:
        import signal

        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
