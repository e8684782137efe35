"""Fault tests with real worker processes and real PostgreSQL:

- the database restarts (a PRIVATE cluster this test starts, never the shared server) while
  jobs run on their last attempt: no attempt spent, no job failed, LISTEN re-established so
  pickup latency is back within 2x (+20 ms noise) within 5 s of the restart;
- a worker stopped with SIGSTOP past its lease and resumed with SIGCONT: its artifacts and
  result are refused, the job's artifacts are exactly those of the attempt that finished;
- a worker killed with SIGKILL mid-write: its partial artifacts are never visible;
- ``kill -9`` of the worker supervisor: its worker processes do not outlive it.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from cellsvc.queue.job import JobState
from cellsvc.store import repo
from cellsvc.store.migrate import upgrade
from cellsvc.store.models import Artifact, ArtifactLink
from tests.service.helpers import HANDLERS, make_queue, submit, wait_for
from tests.service.pgcluster import PrivateCluster, unavailable_reason

REPO = Path(__file__).resolve().parents[2]


def start_worker(url: str, log: Path, *, concurrency: int = 1, lease: float = 1.5,
                 env: dict[str, str] | None = None, prefix: list[str] | None = None
                 ) -> subprocess.Popen[bytes]:
    """``cellsvc worker`` as installed, plus the test handlers."""
    e = {**os.environ, "CELLSVC_HANDLER_MODULES": json.dumps([HANDLERS]),
         "CELLSVC_LOAD_APP_HANDLERS": "0", "CELLSVC_POLL_INTERVAL_S": "5",
         "CELLSVC_DRAIN_TIMEOUT_S": "1", "CELLSVC_LOG_LEVEL": "INFO",
         "PYTHONPATH": str(REPO), **(env or {})}
    with open(log, "ab") as f:
        return subprocess.Popen(
            [*(prefix or []), sys.executable, "-m", "cellsvc.cli", "worker", "--concurrency",
             str(concurrency), "--db", url, "--lease-seconds", str(lease)],
            cwd=REPO, env=e, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)


def stop_all(*procs: subprocess.Popen[bytes]) -> None:
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGCONT)
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=10)


@pytest.fixture(scope="module")
def private_pg() -> Iterator[PrivateCluster]:
    why = unavailable_reason()
    if why is not None:
        if os.environ.get("CELLSVC_REQUIRE_PG") == "1":
            pytest.fail(f"private PostgreSQL cluster required: {why}", pytrace=False)
        pytest.skip(f"private PostgreSQL cluster NOT run: {why}")
    c = PrivateCluster().start()
    yield c
    c.destroy()


def _pickup(q, n: int) -> list[float]:
    """Submit ``n`` jobs one by one to idle workers: submit → start latency (s)."""
    out = []
    for i in range(n):
        j = submit(q, "w", "echo", {"i": i})
        d = wait_for(lambda j=j: (x := q.job(j.id)).terminal and x, timeout=20, what="echo")
        assert d.state is JobState.SUCCEEDED
        out.append(float(d.started_at) - float(d.created_at))
    return out


@pytest.mark.postgres
def test_db_restart_costs_no_attempt_and_listen_comes_back(private_pg: PrivateCluster,
                                                           tmp_path: Path) -> None:
    url = private_pg.create_db("restart")
    upgrade(url)
    q = make_queue(url, db_retry_s=20)
    # Polling every 5 s: only LISTEN/NOTIFY makes pickups fast.
    workers = [start_worker(url, tmp_path / f"w{i}.log", lease=2.0) for i in range(2)]
    try:
        _pickup(q, 2)  # warm-up: both workers up and LISTENing
        before = float(np.median(_pickup(q, 5)))
        jobs = [submit(q, "w", "sleep", {"seconds": 2.5}, max_attempts=1) for _ in range(2)]
        wait_for(lambda: all(q.job(j.id).progress > 0 for j in jobs), timeout=20,
                 what="both jobs running")
        took = private_pg.restart()
        t_up = time.monotonic()
        for j in jobs:
            d = wait_for(lambda j=j: (x := q.job(j.id)).terminal and x, timeout=30)
            assert d.state is JobState.SUCCEEDED, d.error  # not LeaseExpired
            assert d.attempts == 1  # no attempt spent on the restart
        after = float(np.median(_pickup(q, 5)))
        assert time.monotonic() - t_up < 5.0, "pickups after the restart took too long"
        assert after <= 2 * before + 0.02, (before, after)
        logs = "".join((tmp_path / f"w{i}.log").read_text() for i in range(2))
        assert "database connection lost" in logs or "LISTEN connection lost" in logs
        print(f"restart {took:.2f} s; pickup p50 {before * 1e3:.1f} ms before, "
              f"{after * 1e3:.1f} ms after")
    finally:
        stop_all(*workers)
        q.engine.dispose()


def _links(q, jid: str) -> list[tuple[str, str, bool, int | None]]:
    with q.read_session() as s:
        rows = s.execute(select(ArtifactLink.name, ArtifactLink.sha256, ArtifactLink.visible,
                                ArtifactLink.attempt).where(ArtifactLink.job_id == jid)
                         .order_by(ArtifactLink.name)).all()
    return [tuple(r) for r in rows]  # type: ignore[misc]


def _expected(attempt: int, n: int = 3) -> list[tuple[str, str]]:
    return [(f"part{i}.txt", hashlib.sha256(f"attempt {attempt} part {i}\n".encode())
             .hexdigest()) for i in range(n)]


@pytest.mark.postgres
def test_stale_worker_after_sigstop_writes_nothing(pg_url: str, tmp_path: Path) -> None:
    q = make_queue(pg_url)
    rec = tmp_path / "rec"
    rec.mkdir()
    a = start_worker(pg_url, tmp_path / "a.log")
    b = None
    try:
        # busy: attempt 1 pauses without ctx calls, then writes part1 and part2
        j = submit(q, "w", "staged", {"dir": str(rec), "pause_s": 5.0, "busy": True})
        wait_for(lambda: (rec / f"wrote-{j.id}-1-0").exists(), timeout=30, what="part0")
        os.kill(a.pid, signal.SIGSTOP)  # heartbeat and handler frozen: the lease lapses
        b = start_worker(pg_url, tmp_path / "b.log")
        d = wait_for(lambda: (x := q.job(j.id)).terminal and x, timeout=30, what="B done")
        assert d.state is JobState.SUCCEEDED and d.attempts == 2 and d.result["attempt"] == 2
        published = _links(q, j.id)
        os.kill(a.pid, signal.SIGCONT)
        wait_for(lambda: "lease lost" in (tmp_path / "a.log").read_text(), timeout=20,
                 what="A notices its lost lease")
        # A's later writes were refused: no marker, no new link or blob, same result.
        assert not (rec / f"wrote-{j.id}-1-1").exists()
        assert _links(q, j.id) == published
        assert [(n, s) for n, s, vis, att in published if vis and att == 2] == _expected(2)
        assert len(published) == 3
        with q.read_session() as s:
            late = hashlib.sha256(b"attempt 1 part 1\n").hexdigest()
            assert s.get(Artifact, late) is None
        assert q.job(j.id).result == d.result
    finally:
        stop_all(a, *([b] if b else []))
        q.engine.dispose()


@pytest.mark.postgres
def test_crash_mid_write_leaves_no_partial_artifacts(pg_url: str, tmp_path: Path) -> None:
    db_url = pg_url
    q = make_queue(db_url)
    rec = tmp_path / "rec"
    rec.mkdir()
    a = start_worker(db_url, tmp_path / "a.log")
    b = None
    try:
        j = submit(q, "w", "staged", {"dir": str(rec), "pause_s": 60.0})
        wait_for(lambda: (rec / f"wrote-{j.id}-1-0").exists(), timeout=30, what="part0")
        with q.read_session() as s:
            assert repo.list_job_artifacts(s, j.id) == []  # what the API lists
        os.kill(a.pid, signal.SIGKILL)
        a.wait(timeout=10)
        time.sleep(0.3)
        with q.read_session() as s:
            assert repo.list_job_artifacts(s, j.id) == []
        b = start_worker(db_url, tmp_path / "b.log")
        d = wait_for(lambda: (x := q.job(j.id)).terminal and x, timeout=30, what="B done")
        assert d.state is JobState.SUCCEEDED and d.attempts == 2
        with q.read_session() as s:
            arts = repo.list_job_artifacts(s, j.id)
            n_links = s.scalar(select(func.count()).select_from(ArtifactLink)
                               .where(ArtifactLink.job_id == j.id))
        assert [(x["name"], x["sha256"]) for x in arts] == _expected(2)
        assert n_links == 3  # attempt 1's staged part0 is gone
    finally:
        stop_all(a, *([b] if b else []))
        q.engine.dispose()


def _children(pid: int) -> list[int]:
    try:
        txt = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except FileNotFoundError:
        return []
    return [int(x) for x in txt.split()]


def _alive(pid: int) -> bool:
    try:
        st = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return st != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux")
def test_kill9_supervisor_does_not_orphan_workers(sqlite_url: str, tmp_path: Path) -> None:
    q = make_queue(sqlite_url)
    sup = start_worker(sqlite_url, tmp_path / "sup.log", concurrency=2, lease=30,
                       env={"CELLSVC_POLL_INTERVAL_S": "0.2"})
    kids: list[int] = []
    try:
        kids = wait_for(lambda: len(k := _children(sup.pid)) == 2 and k, timeout=30,
                        what="two worker processes")
        j = submit(q, "w", "sleep", {"seconds": 60})
        wait_for(lambda: q.job(j.id).progress > 0, timeout=30, what="job running")
        os.kill(sup.pid, signal.SIGKILL)
        sup.wait(timeout=10)
        wait_for(lambda: not any(_alive(k) for k in kids), timeout=15,
                 what="workers exit with their supervisor")
        # The running job was handed back (drain), not left to a lease timeout.
        d = q.job(j.id)
        assert d.state is JobState.QUEUED and d.attempts == 0, d
    finally:
        stop_all(sup)
        for k in kids:
            if _alive(k):
                os.kill(k, signal.SIGKILL)
        q.engine.dispose()
