"""Fenced writes, quotas, bounds and retention of the queue (in-process workers, SQLite and
PostgreSQL): artifacts staged per attempt and published with the completion, a stale
worker's artifacts/children/result refused, unique artifact names, per-workspace quotas as
QuotaExceeded, bounded options, OverflowError/MemoryError permanent, the database clock for
leases, NOTIFY on retry, purge and workpiece blob removal."""

from __future__ import annotations

import time

import pytest
from sqlalchemy import func, select, update

from cellsvc.errors import InvalidInput, NotFound, QuotaExceeded
from cellsvc.queue.core import Outcome
from cellsvc.queue.job import JobState
from cellsvc.queue.worker import Worker
from cellsvc.store import repo
from cellsvc.store.models import Artifact, ArtifactLink, Job
from tests.service.helpers import ThreadWorkers, make_queue, submit, wait_for


def _visible(q, jid):
    with q.read_session() as s:
        return repo.list_job_artifacts(s, jid)


def _expire(q, jid):
    with q.session() as s:
        s.execute(update(Job).where(Job.id == jid).values(lease_expires_at=time.time() - 100))


def test_artifacts_staged_until_completion_and_stale_writes_refused(db_url: str) -> None:
    q = make_queue(db_url, lease_seconds=30)
    j = submit(q, "w", "sleep", {})
    a = q.claim("A", ["sleep"])
    assert a is not None and a.id == j.id
    sha = q.put_artifact(a, "A", b"partial of A", name="main.src", content_type="text/plain")
    assert sha is not None
    assert _visible(q, j.id) == []  # staged: not listed while the attempt runs
    with q.read_session() as s, pytest.raises(NotFound):
        repo.get_artifact_for_workspace(s, "w", sha)  # nor downloadable by hash
    # A stalls; its lease is reaped and B takes the job over.
    _expire(q, j.id)
    q.reap()
    b = q.claim("B", ["sleep"])
    assert b is not None and b.attempts == 2
    # Everything A writes now is refused: artifacts, children, result.
    assert q.put_artifact(a, "A", b"late A", name="extra.src", content_type="text/plain") is None
    assert q.spawn(a, "A", [("echo", {})], 0) is None
    assert not q.finish(a, "A", Outcome.succeeded({"by": "A"}))
    assert q.put_artifact(b, "B", b"B's program", name="main.src",
                          content_type="text/plain") is not None
    assert q.finish(b, "B", Outcome.succeeded({"by": "B"}))
    done = q.job(j.id)
    assert done.state is JobState.SUCCEEDED and done.result == {"by": "B"}
    arts = _visible(q, j.id)
    assert [(x["name"], x["size"]) for x in arts] == [("main.src", len(b"B's program"))]
    with q.read_session() as s:
        n_links = s.scalar(select(func.count()).select_from(ArtifactLink)
                           .where(ArtifactLink.job_id == j.id))
        kids = s.scalar(select(func.count()).select_from(Job).where(Job.parent_id == j.id))
    assert n_links == 1 and kids == 0  # A's staged link was dropped at publication


def test_artifact_names_unique_per_job_and_failed_job_keeps_its_report(db_url: str) -> None:
    q = make_queue(db_url)
    same = submit(q, "w", "artifact", {"text": "x", "twice": "x"})
    other = submit(q, "w", "artifact", {"text": "x", "twice": "y"})
    with ThreadWorkers(q):
        d1 = wait_for(lambda: (j := q.job(same.id)).terminal and j)
        d2 = wait_for(lambda: (j := q.job(other.id)).terminal and j)
    assert d1.state is JobState.SUCCEEDED and len(_visible(q, same.id)) == 1
    assert d2.state is JobState.FAILED and d2.error["field"] == "name"
    assert "unique per job" in d2.error["message"]
    # A failed attempt's artifacts are published with the failure (reports stay readable).
    assert [x["name"] for x in _visible(q, other.id)] == ["main.src"]
    # Retrying the failed job drops the earlier run's artifacts and wakes the workers.
    with q.session() as s:
        r = q.retry(s, "w", other.id)
    assert r.state is JobState.QUEUED and r.attempts == 0 and _visible(q, other.id) == []


def test_requeued_attempt_artifacts_are_dropped(sqlite_url: str) -> None:
    q = make_queue(sqlite_url)
    j = submit(q, "w", "echo", {})
    a = q.claim("A", ["echo"])
    assert a is not None
    q.put_artifact(a, "A", b"try 1", name="x.txt", content_type="text/plain")
    assert q.finish(a, "A", Outcome.retry({"type": "TransientError", "message": "x"}, 0.0))
    with q.read_session() as s:
        assert s.scalar(select(func.count()).select_from(ArtifactLink)
                        .where(ArtifactLink.job_id == j.id)) == 0


def test_quotas(db_url: str) -> None:
    q = make_queue(db_url, quota_queued_jobs=3, quota_children_per_job=4,
                   quota_artifact_bytes=100, quota_running_jobs=1)
    for i in range(3):
        submit(q, "w", "echo", {"i": i})
    with pytest.raises(QuotaExceeded) as ei:
        submit(q, "w", "echo", {"i": 3})
    assert ei.value.http_status == 429 and ei.value.details["quota"] == "queued_jobs"
    submit(q, "other", "echo", {})  # per workspace
    # running: one job of a workspace at a time; another workspace is not held up
    a = q.claim("A", ["echo"])
    b = q.claim("B", ["echo"])
    assert a is not None and b is not None and {a.workspace, b.workspace} == {"w", "other"}
    assert q.claim("C", ["echo"]) is None  # w's other queued jobs wait for its running one
    # artifact bytes (staged links count as stored)
    assert q.put_artifact(a, "A", b"x" * 60, name="a.bin", content_type="x/y") is not None
    with pytest.raises(QuotaExceeded) as ei:
        q.put_artifact(a, "A", b"y" * 60, name="b.bin", content_type="x/y")
    assert ei.value.details["quota"] == "artifact_bytes"
    assert q.finish(a, "A", Outcome.succeeded({}))
    assert q.finish(b, "B", Outcome.succeeded({}))
    # children per job: a parent asking for 5 children fails permanently, nothing spawned
    with q.session() as s:
        s.execute(update(Job).where(Job.state == "queued").values(state="cancelled"))
    p = submit(q, "w", "fanout", {"n": 5})
    with ThreadWorkers(q):
        d = wait_for(lambda: (j := q.job(p.id)).terminal and j)
    assert d.state is JobState.FAILED and d.attempts == 1
    assert d.error["type"] == "QuotaExceeded" and d.error["field"] == "children"
    with q.read_session() as s:
        assert s.scalar(select(func.count()).select_from(Job)
                        .where(Job.parent_id == p.id)) == 0


def test_bounds_at_submission(sqlite_url: str) -> None:
    q = make_queue(sqlite_url, max_job_attempts=5)
    for kw, fld in (({"priority": 10**6}, "priority"), ({"max_attempts": 6}, "max_attempts"),
                    ({"max_attempts": 0}, "max_attempts")):
        with pytest.raises(InvalidInput) as ei:
            submit(q, "w", "echo", {}, **kw)
        assert ei.value.field == fld
    from cellsvc.queue.registry import load_handlers

    load_handlers()  # the application's handlers (pipeline, commission)
    cell = {"robot": "kuka_kr8_r1620"}
    for opts, fld in (({"workers": 48}, "payload.planner_options"),
                      ({"max_starts": 10**6}, "payload.planner_options"),
                      ({"x": [1e300]}, "payload.planner_options")):
        with pytest.raises(InvalidInput) as ei:
            submit(q, "w", "pipeline", {"cell": cell, "pattern": {"generate": "star"},
                                        "workpiece": {"generate": "blob"},
                                        "planner_options": opts})
        assert ei.value.field == fld, opts
    for extra, fld in (({"pattern": {"generate": "star", "params": {"n": 1e300}}},
                        "payload.pattern"),
                       ({"projection": {"options": {"x": [0.0] * 20_000}}},
                        "payload.projection")):
        with pytest.raises(InvalidInput) as ei:
            submit(q, "w", "pipeline", {"cell": cell, "pattern": {"generate": "star"},
                                        "workpiece": {"generate": "blob"}, **extra})
        assert ei.value.field == fld, extra
    with pytest.raises(InvalidInput) as ei:
        submit(q, "w", "commission", {"cell": cell, "map_grid": [10000, 10000]})
    assert ei.value.field == "payload.map_grid.0"
    with q.read_session() as s:
        assert s.scalar(select(func.count()).select_from(Job)) == 0  # nothing stored


@pytest.mark.parametrize("kind", ["overflow", "memory"])
def test_overflow_and_memory_errors_fail_permanently(sqlite_url: str, kind: str) -> None:
    q = make_queue(sqlite_url)
    j = submit(q, "w", "fail", {"kind": kind}, max_attempts=3)
    w = Worker(q, worker_id="solo")
    while not q.job(j.id).terminal:
        w.run_once()
    d = q.job(j.id)
    assert d.state is JobState.FAILED and d.attempts == 1
    assert d.error["field"] == "payload"
    assert d.error["type"] == ("OverflowError" if kind == "overflow" else "MemoryError")


@pytest.mark.postgres
def test_leases_use_the_database_clock(pg_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A worker host whose clock is an hour behind still holds its lease, and its job is
    claimable although the submitting host's clock is an hour ahead."""
    import cellsvc.queue.core as core
    import cellsvc.store.repo as repo_mod

    q = make_queue(pg_url, lease_seconds=30)
    monkeypatch.setattr(repo_mod, "now", lambda: time.time() + 3600)  # API host ahead
    j = submit(q, "w", "echo", {})
    monkeypatch.setattr(core, "now", lambda: time.time() - 3600)  # worker host behind
    a = q.claim("A", ["echo"])
    assert a is not None and a.id == j.id
    assert q.renew(a, "A") is False
    monkeypatch.undo()
    assert q.reap() == 0 and q.job(j.id).state is JobState.RUNNING
    with q.read_session() as s:
        lease, db_now = s.execute(select(Job.lease_expires_at, func.extract(
            "epoch", func.now())).where(Job.id == j.id)).one()
    assert abs(float(lease) - (float(db_now) + 30)) < 5


@pytest.mark.postgres
def test_retry_and_requeue_notify_listeners(pg_url: str) -> None:
    import psycopg
    from sqlalchemy.engine import make_url

    q = make_queue(pg_url)
    j = submit(q, "w", "fail", {"kind": "invalid"}, max_attempts=1)
    Worker(q, worker_id="w1").run_once()
    assert q.job(j.id).state is JobState.FAILED
    url = make_url(pg_url).set(drivername="postgresql").render_as_string(hide_password=False)
    with psycopg.connect(url, autocommit=True) as conn:
        conn.execute("LISTEN cellsvc_jobs")
        with q.session() as s:
            q.retry(s, "w", j.id)
        got = list(conn.notifies(timeout=3, stop_after=1))
    assert got and got[0].channel == "cellsvc_jobs"


def test_purge_and_workpiece_blob_removal(db_url: str) -> None:
    q = make_queue(db_url)
    with q.session() as s:
        repo.ensure_workspace(s, "w")
        sha_a = repo.put_artifact(s, "w", b"mesh A", name="a.stl", content_type="model/stl")
        sha_b = repo.put_artifact(s, "w", b"mesh B", name="b.stl", content_type="model/stl")
        wa = repo.create_resource(s, "w", "workpiece", "a", {"artifact": sha_a})
        wb = repo.create_resource(s, "w", "workpiece", "b", {"artifact": sha_b})
    old = submit(q, "w", "artifact", {"text": "old"}, resources={
        "workpiece": {"kind": "workpiece", "id": wb["id"]}})
    new = submit(q, "w", "artifact", {"text": "new"})
    with ThreadWorkers(q):
        for j in (old, new):
            wait_for(lambda j=j: q.job(j.id).terminal)
    with q.session() as s:
        repo.delete_resource(s, "w", "workpiece", wa["id"])  # no job uses it: blob goes
        repo.delete_resource(s, "w", "workpiece", wb["id"])  # a job uses it: blob stays
        assert s.get(Artifact, sha_a) is None and s.get(Artifact, sha_b) is not None
        s.execute(update(Job).where(Job.id == old.id).values(
            finished_at=time.time() - 40 * 86400))
    n = q.purge(30 * 86400)
    assert n["jobs"] == 1 and n["workpiece_blobs"] == 1
    with q.read_session() as s:
        assert s.get(Job, old.id) is None and s.get(Job, new.id) is not None
        assert s.get(Artifact, sha_b) is None  # its last job was purged
        assert s.get(Artifact, q.job(new.id).result["sha256"]) is not None
        assert s.get(Artifact, "0" * 64) is None


def test_api_answers_quota_and_bounds_as_problem_json(sqlite_url: str) -> None:
    from fastapi.testclient import TestClient

    from cellsvc.api.app import create_app
    from tests.service.helpers import settings

    app = create_app(settings(sqlite_url, quota_queued_jobs=1))
    with app.state.queue.session() as s:
        tok = repo.create_token(s, "ws", ["submit"])["token"]
    h = {"Authorization": f"Bearer {tok}"}
    with TestClient(app, raise_server_exceptions=False) as c:
        assert c.post("/v1/jobs", json={"type": "echo"}, headers=h).status_code == 201
        r = c.post("/v1/jobs", json={"type": "echo"}, headers=h)
        assert r.status_code == 429 and r.headers["content-type"].startswith(
            "application/problem+json")
        body = r.json()
        assert body["title"] == "Too Many Requests" and body["details"]["quota"] == "queued_jobs"
        r = c.post("/v1/jobs", json={"type": "fanout", "payload": {"n": 10**9}}, headers=h)
        assert r.status_code == 429  # the quota is checked before anything is stored
        jobs = c.get("/v1/jobs", headers=h).json()["items"]
        assert len(jobs) == 1
    app.state.queue.engine.dispose()


def test_cli_maintenance_purge(sqlite_url: str, capsys: pytest.CaptureFixture[str]) -> None:
    from cellsvc.cli import main

    q = make_queue(sqlite_url)
    j = submit(q, "w", "echo", {})
    Worker(q, worker_id="x").run_once()
    with q.session() as s:
        s.execute(update(Job).where(Job.id == j.id).values(finished_at=time.time() - 3 * 86400))
    assert main(["maintenance", "purge", "--db", sqlite_url, "--older-than-days", "2"]) == 0
    assert "purged 1 job(s)" in capsys.readouterr().out
    assert main(["maintenance", "purge", "--db", sqlite_url]) == 2  # no age given
    with q.read_session() as s:
        assert s.get(Job, j.id) is None


def test_legacy_dict_handlers_still_register(sqlite_url: str) -> None:
    """Handlers written before typed payloads (``validate=``, a dict payload) keep working;
    the Job value also answers ``job["id"]`` for code written against the dict form."""
    from cellsvc.queue.registry import register

    def _check(payload: dict[str, object], roles: set[str]) -> None:
        if "x" not in payload:
            raise InvalidInput("x is required", field="payload.x")

    @register("legacy_echo", max_attempts=1, validate=_check)
    def legacy(ctx, payload):  # type: ignore[no-untyped-def]
        assert isinstance(payload, dict)
        return {"x": payload["x"]}

    q = make_queue(sqlite_url)
    with pytest.raises(InvalidInput) as ei:
        submit(q, "w", "legacy_echo", {})
    assert ei.value.field == "payload.x"
    j = submit(q, "w", "legacy_echo", {"x": 5})
    assert j["id"] == j.id and j["state"] == "queued" and j.get("nope") is None
    Worker(q, worker_id="l", types=["legacy_echo"]).run_once()
    assert q.job(j.id).result == {"x": 5}


def test_worker_purges_when_retention_is_set(sqlite_url: str) -> None:
    q = make_queue(sqlite_url, retention_days=1.0)
    j = submit(q, "w", "echo", {})
    w = Worker(q, worker_id="r")
    w.run_once()
    with q.session() as s:
        s.execute(update(Job).where(Job.id == j.id).values(finished_at=time.time() - 2 * 86400))
    w._last_purge = time.monotonic() - 4000  # an hour since the last purge
    w.run_once()
    with q.read_session() as s:
        assert s.get(Job, j.id) is None
