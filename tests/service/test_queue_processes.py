"""The queue with real worker processes (``cellsvc worker``): every job runs exactly once;
a worker killed with SIGKILL mid-job loses its lease and another worker re-runs and
finishes the job; SIGTERM drains (the running job finishes, the process exits 0)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import func, select

from cellsvc.store import repo
from cellsvc.store.models import Job
from tests.service.helpers import HANDLERS, make_queue, wait_for

REPO = Path(__file__).resolve().parents[2]


def _start_workers(url: str, n: int, log: Path, extra_env: dict[str, str] | None = None
                   ) -> subprocess.Popen[bytes]:
    """``cellsvc worker --concurrency n``: a supervisor with n worker processes (n = 1: the
    worker runs in the started process itself)."""
    env = {**os.environ, "CELLSVC_HANDLER_MODULES": json.dumps([HANDLERS]),
           "CELLSVC_LOAD_APP_HANDLERS": "0", "CELLSVC_POLL_INTERVAL_S": "0.2",
           "CELLSVC_DRAIN_TIMEOUT_S": "20", "CELLSVC_LOG_LEVEL": "WARNING",
           "PYTHONPATH": str(REPO), **(extra_env or {})}
    with open(log, "ab") as f:
        return subprocess.Popen(
            [sys.executable, "-m", "cellsvc.cli", "worker", "--concurrency", str(n), "--db", url,
             "--lease-seconds", "2"], cwd=REPO, env=env, stdout=f, stderr=subprocess.STDOUT,
            start_new_session=True)  # own process group: cleanup can kill all of it


def _run_scenario(url: str, tmp: Path, n_workers: int, n_jobs: int) -> None:
    q = make_queue(url)
    rec = tmp / "runs"
    rec.mkdir()
    with q.session() as s:
        repo.ensure_workspace(s, "w")
        # The slow job has the highest priority, so some worker starts on it at once.
        slow = q.submit(s, "w", "record_slow", {"dir": str(rec), "seconds": 1.0},
                        priority=10)[0].id
        ids = [q.submit(s, "w", "record", {"dir": str(rec), "i": i})[0].id
               for i in range(n_jobs)]
    sup = _start_workers(url, n_workers, tmp / "worker.log")
    try:
        # The marker is created (O_EXCL) before its pid is written: wait for the content.
        marker = rec / f"start-{slow}-1"
        text = wait_for(lambda: marker.exists() and marker.read_text().strip(), timeout=30,
                        what="slow job start")
        victim = int(text)
        assert victim != sup.pid  # a worker process, not the supervisor
        os.kill(victim, signal.SIGKILL)  # the supervisor starts a replacement
        done = wait_for(
            lambda: (st := q.states([slow, *ids])) and all(
                j.terminal for j in st.values()) and st,
            timeout=90, what="all jobs terminal")
        assert {j.state for j in done.values()} == {"succeeded"}
        # Exactly once: one record per job, and no job's record was attempted twice.
        runs = sorted(p.name for p in rec.glob("run-*"))
        assert runs == sorted(f"run-{i}" for i in ids)
        assert not list(rec.glob("dup-*"))
        assert all(done[i].attempts == 1 for i in ids)
        # Several worker processes really shared the work.
        pids = {int((rec / f"run-{i}").read_text()) for i in ids}
        assert len(pids) >= 2 and sup.pid not in pids
        # The killed job was re-run by another worker after its lease expired.
        s_job = done[slow]
        assert s_job.attempts == 2 and s_job.result["attempt"] == 2
        assert int((rec / f"start-{slow}-2").read_text()) != victim
        assert s_job.result["pid"] != victim
        # SIGTERM drains: the running job finishes, then all processes exit, status 0.
        with q.session() as s:
            last = q.submit(s, "w", "sleep", {"seconds": 1.0})[0]
        wait_for(lambda: q.job(last.id).state == "running", timeout=20, what="sleep")
        sup.send_signal(signal.SIGTERM)
        assert sup.wait(timeout=30) == 0
        assert q.job(last.id).state == "succeeded"
        with q.session() as s:
            assert s.scalar(select(func.count()).select_from(Job)) == n_jobs + 2
    finally:
        if sup.poll() is None:
            os.killpg(sup.pid, signal.SIGKILL)
            sup.wait()
        q.engine.dispose()


@pytest.mark.postgres
def test_pg_four_workers_500_jobs_exactly_once_and_kill9(pg_url: str, tmp_path: Path) -> None:
    _run_scenario(pg_url, tmp_path, n_workers=4, n_jobs=500)


def test_sqlite_three_workers_exactly_once_and_kill9(sqlite_url: str, tmp_path: Path) -> None:
    _run_scenario(sqlite_url, tmp_path, n_workers=3, n_jobs=150)


def test_sigterm_drain_timeout_releases_the_job(sqlite_url: str, tmp_path: Path) -> None:
    """A job longer than the drain timeout is handed back (queued, attempt refunded) and the
    worker exits 0; the next worker runs it."""
    q = make_queue(sqlite_url)
    with q.session() as s:
        repo.ensure_workspace(s, "w")
        j = q.submit(s, "w", "sleep", {"seconds": 60})[0]
    env_extra = {"CELLSVC_DRAIN_TIMEOUT_S": "0.5"}
    w = _start_workers(sqlite_url, 1, tmp_path / "w.log", env_extra)
    try:
        wait_for(lambda: q.job(j.id).progress > 0, timeout=30, what="sleep running")
        w.send_signal(signal.SIGTERM)
        assert w.wait(timeout=30) == 0
        d = q.job(j.id)
        assert d.state == "queued" and d.attempts == 0 and d.worker_id is None
    finally:
        if w.poll() is None:
            os.killpg(w.pid, signal.SIGKILL)
            w.wait()
        q.engine.dispose()
