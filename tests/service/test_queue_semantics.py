"""Queue semantics with in-process workers on SQLite and PostgreSQL: retries and backoff,
permanent failures, cancel, timeouts, leases and fencing, fan-out without deadlock,
idempotency, artifacts."""

from __future__ import annotations

import time

import pytest
from sqlalchemy import update

from cellsvc.errors import Conflict, InvalidInput
from cellsvc.queue.core import Outcome
from cellsvc.queue.worker import Worker
from cellsvc.store import repo
from cellsvc.store.models import Artifact, Job
from tests.service.helpers import ThreadWorkers, make_queue, submit, wait_for


def _done(q, jid):
    j = q.job(jid)
    return j if j.terminal else None


def test_retry_backoff_permanent_failure_and_crash(db_url: str) -> None:
    q = make_queue(db_url)
    transient = submit(q, "w", "fail", {"kind": "transient", "until_attempt": 3})
    invalid = submit(q, "w", "fail", {"kind": "invalid"})
    crash = submit(q, "w", "fail", {"kind": "crash"}, max_attempts=2)
    w = Worker(q, worker_id="solo")
    t0 = time.time()
    while any(not _done(q, j.id) for j in (transient, invalid, crash)):
        if not w.run_once():
            time.sleep(0.02)
        assert time.time() - t0 < 20
    t, i, c = (q.job(j.id) for j in (transient, invalid, crash))
    assert t.state == "succeeded" and t.attempts == 3 and t.result == {"attempt": 3}
    # Backoff 0.05 s then 0.1 s: the job cannot have finished sooner than their sum.
    assert t.finished_at - t.created_at >= 0.15
    assert i.state == "failed" and i.attempts == 1  # never retried
    assert i.error["type"] == "InvalidInput" and i.error["field"] == "payload.kind"
    assert c.state == "failed" and c.attempts == 2
    assert c.error["type"] == "RuntimeError" and "Traceback" in c.error["details"][
        "traceback"]


def test_cancel_queued_and_running(db_url: str) -> None:
    q = make_queue(db_url)
    queued = submit(q, "w", "echo", {})
    with q.session() as s:
        assert q.cancel(s, "w", queued.id).state == "cancelled"
    running = submit(q, "w", "sleep", {"seconds": 30})
    with ThreadWorkers(q):
        wait_for(lambda: q.job(running.id).state == "running", what="running")
        with q.session() as s:
            q.cancel(s, "w", running.id)
        j = wait_for(lambda: _done(q, running.id), timeout=5, what="cancel")
    assert j.state == "cancelled" and j.finished_at - j.started_at < 5
    assert q.job(queued.id).attempts == 0  # it never ran


def test_timeout_fails_permanently(sqlite_url: str) -> None:
    q = make_queue(sqlite_url)
    j = submit(q, "w", "timeout", {})
    with ThreadWorkers(q):
        d = wait_for(lambda: _done(q, j.id), timeout=10)
    assert d.state == "failed" and d.error["type"] == "JobTimeout"


def test_lease_expiry_requeues_and_fences_the_old_worker(db_url: str) -> None:
    q = make_queue(db_url, lease_seconds=0.5)
    j = submit(q, "w", "echo", {"x": 1}, max_attempts=1)
    submit(q, "w", "echo", {"x": 2}, max_attempts=2)  # to claim later
    a = q.claim("A", ["echo"])
    assert a is not None and a.attempts == 1
    # A stalls past its lease; the reaper fails the 1-attempt job, then re-queues the other.
    with q.session() as s:
        s.execute(update(Job).where(Job.id == a.id).values(lease_expires_at=time.time() - 1))
    assert q.reap() == 1
    assert q.job(j.id).state == "failed"
    assert q.job(j.id).error["type"] == "LeaseExpired"
    # The stalled worker can no longer write anything.
    assert q.renew(a, "A") is None
    assert not q.finish(a, "A", Outcome.succeeded({}))
    b1 = q.claim("B", ["echo"])
    assert b1 is not None and b1.payload == {"x": 2}
    with q.session() as s:
        s.execute(update(Job).where(Job.id == b1.id).values(lease_expires_at=time.time() - 1))
    q.reap()
    b2 = q.claim("C", ["echo"])
    assert b2 is not None and b2.id == b1.id and b2.attempts == 2
    assert not q.finish(b1, "B", Outcome.succeeded({"stale": True}))
    assert q.finish(b2, "C", Outcome.succeeded({"fresh": True}))
    assert q.job(b2.id).result == {"fresh": True}


def test_fanout_cannot_deadlock(db_url: str) -> None:
    """Two workers, three parents each fanning out: every waiting worker runs children."""
    q = make_queue(db_url)
    parents = [submit(q, "w", "fanout", {"n": 4, "child_type": "fanout",
                                         "child": {"n": 2}}) for _ in range(3)]
    with ThreadWorkers(q, 2):
        for p in parents:
            d = wait_for(lambda p=p: _done(q, p.id), timeout=30, what="fan-out")
            assert d.state == "succeeded", d.error
            # each child sums its 2 echo grandchildren 0 + 1; the parent sums 4 children
            assert d.result["sum"] == 0
    with q.session() as s:
        kids, _ = repo.list_jobs(s, "w", parent_id=parents[0].id, limit=200)
    assert len(kids) == 4 and all(k["state"] == "succeeded" for k in kids)


def test_child_failure_fails_parent(sqlite_url: str) -> None:
    q = make_queue(sqlite_url)
    p = submit(q, "w", "fanout", {"n": 2, "child_type": "fail", "child": {"kind": "invalid"}},
               max_attempts=1)
    with ThreadWorkers(q):
        d = wait_for(lambda: _done(q, p.id), timeout=20)
    assert d.state == "failed" and d.error["type"] == "ChildJobFailed"
    assert d.error["details"]["error"]["type"] == "InvalidInput"


def test_drain_release_refunds_attempt(sqlite_url: str) -> None:
    q = make_queue(sqlite_url)
    j = submit(q, "w", "sleep", {"seconds": 30})
    w = Worker(q, worker_id="drainer")
    claimed = w.claim()
    assert claimed is not None
    import threading

    t = threading.Thread(target=w.execute, args=(claimed,))
    t.start()
    wait_for(lambda: q.job(j.id).progress > 0, what="progress")
    w.release_all()
    t.join(timeout=5)
    d = q.job(j.id)
    assert d.state == "queued" and d.attempts == 0 and d.worker_id is None


def test_idempotent_submit(db_url: str) -> None:
    q = make_queue(db_url)
    a = submit(q, "w", "echo", {"a": 1}, idempotency_key="k1")
    b = submit(q, "w", "echo", {"a": 1}, idempotency_key="k1")
    assert a.id == b.id
    with pytest.raises(Conflict):
        submit(q, "w", "echo", {"a": 2}, idempotency_key="k1")
    # Keys are per workspace.
    assert submit(q, "other", "echo", {"a": 2}, idempotency_key="k1").id != a.id
    with pytest.raises(InvalidInput) as ei:
        submit(q, "w", "no-such-type", {})
    assert ei.value.field == "type"


def test_artifacts_are_hash_verified(sqlite_url: str) -> None:
    q = make_queue(sqlite_url)
    j = submit(q, "w", "artifact", {"text": "hello"})
    j2 = submit(q, "w", "artifact", {"text": "hello", "seed": 7})
    with ThreadWorkers(q):
        d = wait_for(lambda: _done(q, j.id))
        d2 = wait_for(lambda: _done(q, j2.id))
    assert d.state == "succeeded" and d2.result["seed"] == 7
    assert d.result["sha256"] == d2.result["sha256"]  # content addressed
    # Seed derived from the job id is deterministic.
    assert d.result["seed"] == int(__import__("hashlib").sha256(
        j.id.encode()).hexdigest()[:8], 16)
    with q.session() as s:
        assert repo.list_job_artifacts(s, j.id)[0]["name"] == "main.src"
        s.execute(update(Artifact).values(data=b"tampered"))
    with q.session() as s, pytest.raises(repo.ArtifactCorrupt):
        repo.get_artifact_bytes(s, d.result["sha256"])


def test_payload_refs_pin_versions(sqlite_url: str) -> None:
    q = make_queue(sqlite_url)
    with q.session() as s:
        repo.ensure_workspace(s, "w")
        r = repo.create_resource(s, "w", "cell", "c", {"v": 1})
    j = submit(q, "w", "load", {"cell": {"$ref": {"kind": "cell", "id": r["id"]}}},
               resources={"cell": {"kind": "cell", "id": r["id"]}})
    with q.session() as s:
        repo.update_resource(s, "w", "cell", r["id"], None, {"v": 2})
    with ThreadWorkers(q):
        d = wait_for(lambda: _done(q, j.id))
    assert d.state == "succeeded", d.error
    # Edited after submission, but the job sees the version it was submitted with.
    assert d.result["loaded"]["body"] == {"v": 1} and d.result["pinned"] == 1
    with pytest.raises(Exception) as ei:
        submit(q, "w", "load", {"cell": {"$ref": {"kind": "cell", "id": "nope"}}})
    assert getattr(ei.value, "field", "") == "payload.cell"


def test_sqlite_readers_do_not_wait_for_the_writer(sqlite_url: str) -> None:
    q = make_queue(sqlite_url)
    j = submit(q, "w", "echo", {})
    with q.session() as s:  # holds the single write lock (BEGIN IMMEDIATE) ...
        s.execute(update(Job).where(Job.id == j.id).values(priority=5))
        t0 = time.monotonic()
        assert q.job(j.id).priority == 0  # ... a reader sees the last commit at once
        assert time.monotonic() - t0 < 1.0
        assert q.claim("x", ["other-type"]) is None  # idle peek: no write lock needed
        assert time.monotonic() - t0 < 1.0
    assert q.job(j.id).priority == 5


def test_cancel_cascades_to_children(sqlite_url: str) -> None:
    q = make_queue(sqlite_url)
    p = submit(q, "w", "fanout", {"n": 3, "child_type": "sleep", "child": {"seconds": 30}})
    with ThreadWorkers(q):
        kids = wait_for(lambda: len(ks := _kids(q, p.id)) == 3 and ks, what="children")
        wait_for(lambda: any(k["state"] == "running" for k in _kids(q, p.id)),
                 what="a child running")
        with q.session() as s:
            q.cancel(s, "w", p.id)
        d = wait_for(lambda: _done(q, p.id), timeout=10, what="parent cancelled")
        states = wait_for(lambda: (ks := _kids(q, p.id)) and all(
            k["state"] in repo.TERMINAL_STATES for k in ks) and ks, timeout=10)
    assert d.state == "cancelled" and len(kids) == 3
    assert {k["state"] for k in states} == {"cancelled"}


def _kids(q, pid):
    with q.read_session() as s:
        return repo.list_jobs(s, "w", parent_id=pid, limit=50)[0]


@pytest.mark.postgres
def test_concurrent_same_idempotency_key_makes_one_job(pg_url: str) -> None:
    import concurrent.futures

    q = make_queue(pg_url)
    submit(q, "w", "echo", {"warm": True})
    barrier = __import__("threading").Barrier(6)

    def go(_: int) -> str:
        barrier.wait()
        return submit(q, "w", "echo", {"same": 1}, idempotency_key="race").id

    with concurrent.futures.ThreadPoolExecutor(6) as ex:
        ids = set(ex.map(go, range(6)))
    assert len(ids) == 1
    with q.session() as s:
        assert len(repo.list_jobs(s, "w", limit=50)[0]) == 2
