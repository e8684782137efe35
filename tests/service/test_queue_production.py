"""Production exposes only production: a service started the way it is installed (no test
handler modules configured) knows only the application's job types, answers 422 to the
queue's test types (``fanout``, ``sleep``, ...) and to unbounded options."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]
TEST_TYPES = {"echo", "sleep", "fail", "fanout", "record", "artifact", "staged"}


def _env(url: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CELLSVC_")}
    return {**env, "CELLSVC_DATABASE_URL": url, "CELLSVC_LOG_LEVEL": "WARNING"}


def test_worker_registry_has_no_test_handlers(sqlite_url: str) -> None:
    # What `cellsvc worker` and `cellsvc serve` load (worker_main / create_app).
    code = ("import json; from cellsvc.settings import Settings; "
            "from cellsvc.queue.registry import load_handlers; s = Settings(); "
            "print(json.dumps(load_handlers(s.handler_modules, app=s.load_app_handlers)))")
    out = subprocess.run([sys.executable, "-c", code], env=_env(sqlite_url), cwd="/",
                         capture_output=True, text=True, timeout=120, check=True)
    types = set(json.loads(out.stdout.strip().splitlines()[-1]))
    assert {"pipeline", "commission", "placement_eval"} <= types
    assert not types & TEST_TYPES, types


def test_installed_api_rejects_test_job_types_and_unbounded_options(sqlite_url: str,
                                                                    tmp_path: Path) -> None:
    env = _env(sqlite_url)
    cli = [sys.executable, "-m", "cellsvc.cli"]
    from cellsvc.store import repo
    from tests.service.helpers import make_queue

    q = make_queue(sqlite_url)
    with q.session() as s:
        tok = repo.create_token(s, "acme", ["submit"])["token"]
    q.engine.dispose()
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    log = open(tmp_path / "serve.log", "wb")  # closed in finally
    srv = subprocess.Popen([*cli, "serve", "--port", str(port)], env=env, cwd="/", stdout=log,
                           stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    h = {"Authorization": f"Bearer {tok}"}
    try:
        t0 = time.monotonic()
        while True:
            try:
                if httpx.get(f"{base}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert srv.poll() is None and time.monotonic() - t0 < 90, \
                (tmp_path / "serve.log").read_text()
            time.sleep(0.2)
        for jt, payload in (("fanout", {"n": 10_000_000}), ("sleep", {"seconds": 3600}),
                            ("echo", {})):
            r = httpx.post(f"{base}/v1/jobs", json={"type": jt, "payload": payload},
                           headers=h, timeout=30)
            assert r.status_code == 422, r.text
            assert r.headers["content-type"].startswith("application/problem+json")
            assert r.json()["field"] == "type"
        r = httpx.post(f"{base}/v1/jobs", headers=h, timeout=30, json={
            "type": "pipeline", "payload": {
                "cell": {"robot": "kuka_kr8_r1620"}, "workpiece": {"generate": "blob"},
                "pattern": {"generate": "star"}, "planner_options": {"workers": 48}}})
        assert r.status_code == 422, r.text
        assert r.json()["field"] == "payload.planner_options"
        r = httpx.get(f"{base}/v1/jobs", headers=h, timeout=30)
        assert r.status_code == 200 and r.json()["items"] == []  # nothing stored
    finally:
        srv.terminate()
        srv.wait(timeout=30)
        log.close()
