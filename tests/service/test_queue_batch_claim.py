"""Batch claims (issue 30): short jobs are claimed several at a time in one statement
(PostgreSQL), without losing exactly-once, priority order, the running quota or drain."""

from __future__ import annotations

import threading

import pytest

from cellsvc.queue.core import Outcome
from cellsvc.queue.job import JobState
from cellsvc.queue.registry import load_handlers
from cellsvc.queue.worker import Worker
from tests.service.helpers import HANDLERS, make_queue, submit

pytestmark = pytest.mark.postgres


@pytest.fixture(autouse=True)
def _handlers() -> None:
    load_handlers([HANDLERS], app=False)


def test_batch_claim_order_fence_and_quota(pg_url: str) -> None:
    q = make_queue(pg_url, quota_running_jobs=5)
    ids = [submit(q, "a", "echo", {"i": i}, priority=i % 3).id for i in range(8)]
    got = q.claim_batch("w1", ["echo"], 4)
    assert len(got) == 4 and all(j.state is JobState.RUNNING and j.attempts == 1 for j in got)
    assert [j.priority for j in got] == [2, 2, 1, 1]  # the highest first, in order
    # another claimer skips them; the quota (5 running) allows 1 more, not a batch of 4
    more = q.claim_batch("w2", ["echo"], 4)
    assert len(more) == 1 and more[0].id not in {j.id for j in got}
    assert q.claim_batch("w2", ["echo"], 4) == []  # at the quota
    # every claimed job is fenced on its claimer
    assert not q.finish(got[0], "w2", Outcome.succeeded({}), staged=False)
    assert q.finish(got[0], "w1", Outcome.succeeded({}), staged=False)
    assert q.job(got[0].id).state is JobState.SUCCEEDED
    assert len(set(ids)) == 8
    q.close_hot()
    q.engine.dispose()


def test_worker_batches_run_each_job_once_and_drain_hands_back(pg_url: str) -> None:
    q = make_queue(pg_url)
    n = 60
    ids = [submit(q, "b", "echo", {"i": i}).id for i in range(n)]
    workers = [Worker(q, types=["echo"]) for _ in range(3)]
    stop = threading.Event()
    ts = [threading.Thread(target=w.run, args=(stop,), kwargs={"exit_when_idle": True})
          for w in workers]
    for t in ts:
        t.start()
    for t in ts:
        t.join(60)
    jobs = [q.job(i) for i in ids]
    assert all(j.state is JobState.SUCCEEDED and j.attempts == 1 for j in jobs)
    assert sum(w.jobs_done for w in workers) == n  # exactly once
    # drain: jobs claimed in a batch but not started go back, attempt refunded
    more = [submit(q, "b", "echo", {"k": i}).id for i in range(6)]
    w = Worker(q, types=["echo"])
    w._last_duration = 0.0  # as after a short job: the next claim is a batch
    w.run(threading.Event(), max_jobs=1)
    states = [q.job(i) for i in more]
    assert sum(j.state is JobState.SUCCEEDED for j in states) == 1
    back = [j for j in states if j.state is JobState.QUEUED]
    assert len(back) == 5 and all(j.attempts == 0 for j in back)
    assert w._buffer == [] and w._leases == []
    q.close_hot()
    q.engine.dispose()
