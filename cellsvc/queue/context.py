"""What a job handler sees: ``JobContext`` (progress, artifacts, resources, child jobs).

Every write through the context is fenced on (worker, attempt) by the queue: after a lost
lease the context raises ``LeaseLost`` and nothing of this execution is stored. Artifacts
are staged under the attempt and become visible when the attempt completes.

Waiting for children (``ctx.wait``): the parent keeps its worker slot and its lease (the
heartbeat thread renews it) and, while any of its children is still queued, claims and runs
that child itself in the same process. So N workers that all run fanning-out parents cannot
deadlock: every waiting worker makes progress on the children it waits for, and children
that another worker already runs finish independently. Re-queuing a waiting parent would
free the slot but needs resumable handlers; polling + running children inline does not.
"""

from __future__ import annotations

import hashlib
import math
import os
import threading
import time
from types import TracebackType
from typing import TYPE_CHECKING, Any

from cellsvc.errors import CellsvcError, InvalidInput, TransientError
from cellsvc.queue.job import Job, JobState, JsonObject, ResourcePin

if TYPE_CHECKING:
    from cellsvc.queue.worker import Worker


class JobControl(BaseException):
    """Base of the control exceptions raised from ctx calls. BaseException so that a
    handler's ``except Exception`` cannot swallow them."""


class JobCancelled(JobControl):
    """The job was cancelled; the handler should stop (raised by ctx.progress / ctx.wait)."""


class LeaseLost(JobControl):
    """Another worker owns this job now; this execution must stop and write nothing."""


class JobReleased(JobControl):
    """The worker is draining (SIGTERM) and hands the job back to the queue."""


class JobTimeout(CellsvcError):
    """The handler ran past its ``timeout_s`` (seen at its next ctx call)."""


class ChildJobFailed(CellsvcError):
    """A child job failed or was cancelled; ``details`` carries its id and error."""

    http_status = 422


def role_resources(pins: dict[str, ResourcePin]) -> dict[str, ResourcePin]:
    """Roles given at submission ("$ref"s pinned from the payload are "payload.<path>")."""
    return {k: v for k, v in pins.items() if not k.startswith("payload.")}


def touch_alive(settings: Any) -> None:
    """Mark this worker alive (``settings.worker_alive_file``); never fails the caller."""
    path = settings.worker_alive_file
    if path:
        try:
            with open(path, "a"):
                os.utime(path, None)
        except OSError:
            pass


class Lease:
    """Heartbeat thread: renews the lease every lease/3 s and picks up cancel requests."""

    def __init__(self, worker: Worker, job: Job) -> None:
        self.worker = worker
        self.job = job
        self.cancelled = job.cancel_requested
        self.lost = False
        self.release = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"lease-{job.id}")

    def __enter__(self) -> Lease:
        self._thread.start()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        period = max(0.05, self.worker.queue.settings.lease_seconds / 3)
        while not self._stop.wait(period):
            touch_alive(self.worker.queue.settings)  # alive while a long job runs
            try:
                # Queue.renew retries a lost connection itself (settings.db_retry_s).
                r = self.worker.queue.renew(self.job, self.worker.worker_id)
            except Exception:  # database still away: try again next period
                continue
            if r is None:
                self.lost = True
                return
            self.cancelled = self.cancelled or r


class JobContext:
    def __init__(self, worker: Worker, job: Job, lease: Lease) -> None:
        self._worker = worker
        self._queue = worker.queue
        self._job = job
        self._lease = lease
        self._t0 = time.monotonic()
        self._timeout = job.timeout_s
        self._last_write = 0.0
        self._spawn_calls = 0
        self.staged = 0  # artifacts written by this attempt
        self.job_id: str = job.id
        self.workspace: str = job.workspace
        self.attempt: int = job.attempts
        self.job_type: str = job.type
        self._pins: dict[str, ResourcePin] = dict(job.resources)
        # Roles given at submission; "$ref"s found in the payload are pinned too (keys
        # "payload.<path>") but only consulted by load_resource.
        self.resources: dict[str, ResourcePin] = role_resources(self._pins)
        seed = job.payload.get("seed")
        self.seed: int = (
            int(seed) if isinstance(seed, int) and not isinstance(seed, bool)
            else int(hashlib.sha256(self.job_id.encode()).hexdigest()[:8], 16)
        )

    # ------------------------------------------------------------ control

    def check(self) -> None:
        """Raise if the job was cancelled, lost, released or timed out (cheap, no DB)."""
        if self._lease.lost:
            raise LeaseLost(self.job_id)
        if self._lease.release:
            raise JobReleased(self.job_id)
        if self._lease.cancelled:
            raise JobCancelled(self.job_id)
        if self._timeout is not None and time.monotonic() - self._t0 > self._timeout:
            raise JobTimeout(
                f"job ran longer than its timeout of {self._timeout} s",
                details={"timeout_s": self._timeout},
            )

    def _renewed(self, r: bool | None) -> None:
        if r is None:
            self._lease.lost = True
        elif r:
            self._lease.cancelled = True
        self.check()

    def progress(self, fraction: float, message: str = "") -> None:
        """Persist progress (throttled to ~5 writes/s), renew the lease, raise on cancel."""
        if not isinstance(fraction, int | float) or not math.isfinite(fraction):
            raise InvalidInput("progress fraction must be a finite number", field="fraction")
        fraction = min(1.0, max(0.0, float(fraction)))
        self.check()
        t = time.monotonic()
        if t - self._last_write >= 0.2 or fraction >= 1.0:
            self._last_write = t
            self._renewed(self._queue.renew(self._job, self._worker.worker_id,
                                            progress=fraction, message=str(message)))
        self._worker.on_progress(self._job, fraction, str(message))

    # ------------------------------------------------------------ artifacts and resources

    def put_artifact(self, data: bytes, *, name: str, content_type: str) -> str:
        """Stage an artifact of this attempt (visible when the job completes). Names are
        unique per job: the same name twice must carry the same bytes."""
        if not isinstance(data, bytes | bytearray | memoryview):
            raise InvalidInput("artifact data must be bytes", field="data")
        # The name is made a safe single file name (cellsvc.naming) where it is stored.
        self.check()
        sha = self._queue.put_artifact(self._job, self._worker.worker_id, bytes(data),
                                       name=name, content_type=content_type)
        if sha is None:
            self._lease.lost = True
            raise LeaseLost(self.job_id)
        self.staged += 1
        return sha

    def get_artifact(self, sha256: str) -> bytes:
        return self._queue.get_artifact(self.workspace, sha256)

    def load_resource(self, kind: str, resource_id: str, version: int | None = None
                      ) -> dict[str, object]:
        """The resource of this workspace; without ``version``, the version the job was
        submitted with (if it references the resource), else the latest."""
        if version is None:
            for ref in self._pins.values():
                if ref.get("id") == resource_id and ref.get("kind") == kind:
                    version = ref["version"]
        d = self._queue.load_resource(self.workspace, kind, resource_id, version)
        return {k: d[k] for k in ("id", "kind", "version", "name", "body")}

    # ------------------------------------------------------------ child jobs

    def spawn(self, children: list[tuple[str, dict[str, object]]]) -> list[str]:
        """Enqueue child jobs (fenced; bounded by the children-per-job quota)."""
        self.check()
        call = self._spawn_calls
        self._spawn_calls += 1
        ids = self._queue.spawn(self._job, self._worker.worker_id, children, call)
        if ids is None:
            self._lease.lost = True
            raise LeaseLost(self.job_id)
        return ids

    def wait(self, child_ids: list[str], timeout_s: float | None = None) -> list[JsonObject]:
        """Results of the children in order; runs queued children inline while waiting."""
        t0 = time.monotonic()
        pause = 0.01
        while True:
            self.check()
            st = self._queue.states(child_ids)
            missing = [c for c in child_ids if c not in st]
            if missing:
                raise InvalidInput(f"unknown child jobs {missing}", field="child_ids")
            for c in child_ids:
                if st[c].state in (JobState.FAILED, JobState.CANCELLED):
                    # Cancelling a parent cancels its children: report it as our own cancel.
                    self._renewed(self._queue.renew(self._job, self._worker.worker_id))
                    raise ChildJobFailed(
                        f"child job {c} ({st[c].type}) {st[c].state.value}",
                        details={"child_id": c, "error": st[c].error},
                    )
            if all(st[c].state is JobState.SUCCEEDED for c in child_ids):
                return [st[c].result or {} for c in child_ids]
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                raise TransientError(
                    f"children not finished after {timeout_s} s",
                    details={"pending": [c for c in child_ids
                                         if st[c].state is not JobState.SUCCEEDED]},
                )
            queued = [c for c in child_ids if st[c].state is JobState.QUEUED]
            job = self._worker.claim(only_ids=queued) if queued else None
            if job is not None:
                self._worker.execute(job)
                pause = 0.01
            else:
                time.sleep(pause)
                pause = min(pause * 2, 0.25)
