"""Small helpers shared by the service tests."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from cellsvc.queue.core import Queue
from cellsvc.queue.worker import Worker
from cellsvc.settings import Settings
from cellsvc.store import repo

HANDLERS = "tests.service.qhandlers"


def settings(url: str, **kw: Any) -> Settings:
    base: dict[str, Any] = dict(database_url=url, lease_seconds=2.0, poll_interval_s=0.05,
                                backoff_base_s=0.05, backoff_max_s=0.2,
                                handler_modules=[HANDLERS], load_app_handlers=False)
    base.update(kw)
    return Settings(**base)


def make_queue(url: str, **kw: Any) -> Queue:
    return Queue(settings(url, **kw))


def submit(q: Queue, ws: str, job_type: str, payload: dict[str, Any], **kw: Any
           ) -> dict[str, Any]:
    with q.session() as s:
        repo.ensure_workspace(s, ws)
        return q.submit(s, ws, job_type, payload, **kw)[0]


def wait_for(pred: Callable[[], Any], timeout: float = 20.0, what: str = "condition",
             poll: float = 0.05) -> Any:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = pred()
        if v:
            return v
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")



def wait_job(client: Any, headers: dict[str, str], job_id: str, timeout: float = 120,
             poll: float = 0.1) -> dict[str, Any]:
    """Poll GET /v1/jobs/{id} through a TestClient until the job is terminal."""
    def done() -> dict[str, Any] | None:
        j: dict[str, Any] = client.get(f"/v1/jobs/{job_id}", headers=headers).json()
        return j if j["state"] in ("succeeded", "failed", "cancelled") else None

    return wait_for(done, timeout=timeout, what=f"job {job_id} to finish", poll=poll)

class ThreadWorkers:
    """n in-process worker threads (each its own Worker) for fast queue tests."""

    def __init__(self, q: Queue, n: int = 1) -> None:
        self.stop = threading.Event()
        self.workers = [Worker(q, worker_id=f"t{i}") for i in range(n)]
        self.threads = [threading.Thread(target=w.run, args=(self.stop,), daemon=True)
                        for w in self.workers]

    def __enter__(self) -> ThreadWorkers:
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=10)
