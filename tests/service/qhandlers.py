"""Handlers used only by the queue/API tests and benches (imported by workers via
CELLSVC_HANDLER_MODULES). Production never registers them: the installed service knows only
``cellsvc.jobs`` (tests/service/test_queue_production.py proves it).

Executions are recorded as files created with O_EXCL: a second execution of the same job
cannot create its file and leaves a ``dup-`` marker instead."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from cellsvc.errors import InvalidInput, TransientError
from cellsvc.queue.context import JobContext
from cellsvc.queue.registry import register

Result = dict[str, object]


class Free(BaseModel):
    """Any JSON object (the queue's own tests send arbitrary payloads)."""

    model_config = ConfigDict(extra="allow")


def _record(dirname: str, name: str, text: str) -> None:
    path = Path(dirname) / name
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        (Path(dirname) / f"dup-{name}-{os.getpid()}-{time.time_ns()}").write_text(text)
        return
    with os.fdopen(fd, "w") as f:
        f.write(text)


# ---------------------------------------------------------------- queue mechanics


@register("echo", payload=Free, max_attempts=1)
def echo(ctx: JobContext, payload: Free) -> Result:
    return payload.model_dump()


class SleepPayload(BaseModel):
    model_config = ConfigDict(extra="forbid")
    seconds: float = Field(default=1.0, ge=0, le=3600)
    value: int | None = None


@register("sleep", payload=SleepPayload)
def sleep(ctx: JobContext, payload: SleepPayload) -> Result:
    seconds = payload.seconds
    t0 = time.monotonic()
    while (el := time.monotonic() - t0) < seconds:
        ctx.progress(el / seconds if seconds else 1.0, f"slept {el:.1f}/{seconds} s")
        time.sleep(min(0.05, seconds - el))
    ctx.progress(1.0, "done")
    return {"slept_s": seconds, "value": payload.value or 0}


class FailPayload(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["invalid", "transient", "crash", "overflow", "memory"] = "invalid"
    until_attempt: int | None = None
    value: int | None = None


@register("fail", payload=FailPayload, max_attempts=3)
def fail(ctx: JobContext, payload: FailPayload) -> Result:
    """Fail while attempt < until_attempt (default: always)."""
    if payload.until_attempt is not None and ctx.attempt >= payload.until_attempt:
        return {"attempt": ctx.attempt}
    if payload.kind == "invalid":
        raise InvalidInput("fail handler asked to fail", field="payload.kind")
    if payload.kind == "transient":
        raise TransientError(f"transient failure on attempt {ctx.attempt}")
    if payload.kind == "overflow":
        raise OverflowError("math range error")
    if payload.kind == "memory":
        raise MemoryError("cannot allocate 10^12 poses")
    raise RuntimeError(f"unexpected crash on attempt {ctx.attempt}")


class FanoutPayload(BaseModel):
    model_config = ConfigDict(extra="forbid")
    n: int = Field(default=3, ge=0)
    child_type: str = "echo"
    child: dict[str, object] = Field(default_factory=dict)
    timeout_s: float | None = None
    value: int | None = None


@register("fanout", payload=FanoutPayload)
def fanout(ctx: JobContext, payload: FanoutPayload) -> Result:
    """Spawn ``n`` echo (or ``child_type``) children and sum their ``value``s."""
    ids = ctx.spawn([(payload.child_type, {"value": i, **payload.child})
                     for i in range(payload.n)])
    results = ctx.wait(ids, timeout_s=payload.timeout_s)
    total = 0
    for r in results:
        v = r.get("value", 0)
        total += v if isinstance(v, int) else 0
    return {"children": ids, "sum": total}


# ---------------------------------------------------------------- exactly-once records


class RecordPayload(BaseModel):
    model_config = ConfigDict(extra="forbid")
    dir: str
    i: int | None = None
    seconds: float = 1.0
    first_seconds: float = 60.0


@register("record", payload=RecordPayload, max_attempts=1)
def record(ctx: JobContext, payload: RecordPayload) -> Result:
    _record(payload.dir, f"run-{ctx.job_id}", str(os.getpid()))
    return {"pid": os.getpid(), "i": payload.i}


@register("record_slow", payload=RecordPayload, max_attempts=3)
def record_slow(ctx: JobContext, payload: RecordPayload) -> Result:
    # One marker per attempt: the test kills the pid of attempt 1.
    _record(payload.dir, f"start-{ctx.job_id}-{ctx.attempt}", str(os.getpid()))
    # The first attempt runs long, so a test can always kill it mid-job, however slow the
    # machine; later attempts are short.
    seconds = payload.first_seconds if ctx.attempt == 1 else payload.seconds
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        ctx.progress((time.monotonic() - t0) / seconds, "working")
        time.sleep(0.05)
    return {"pid": os.getpid(), "attempt": ctx.attempt}


class ArtifactPayload(BaseModel):
    model_config = ConfigDict(extra="forbid")
    text: str = "DEF main()\nEND\n"
    name: str = "main.src"
    content_type: str = "text/plain; charset=utf-8"
    seed: int | None = None
    twice: str | None = None  # write `name` a second time with this text


@register("artifact", payload=ArtifactPayload, max_attempts=1)
def artifact(ctx: JobContext, payload: ArtifactPayload) -> Result:
    sha = ctx.put_artifact(payload.text.encode(), name=payload.name,
                           content_type=payload.content_type)
    assert ctx.get_artifact(sha) == payload.text.encode()
    if payload.twice is not None:
        ctx.put_artifact(payload.twice.encode(), name=payload.name,
                         content_type=payload.content_type)
    return {"sha256": sha, "seed": ctx.seed}


class StagedPayload(BaseModel):
    """Fault tests: write ``n`` artifacts, leaving ``<dir>/wrote-<job>-<attempt>-<i>``
    markers; on attempt 1 pause ``pause_s`` after the first (the test kills or stops the
    process there)."""

    model_config = ConfigDict(extra="forbid")
    dir: str
    n: int = 3
    pause_s: float = 30.0
    busy: bool = False  # pause without ctx calls (a stopped process makes none either)


@register("staged", payload=StagedPayload, max_attempts=3)
def staged(ctx: JobContext, payload: StagedPayload) -> Result:
    shas = []
    for i in range(payload.n):
        shas.append(ctx.put_artifact(f"attempt {ctx.attempt} part {i}\n".encode(),
                                     name=f"part{i}.txt", content_type="text/plain"))
        _record(payload.dir, f"wrote-{ctx.job_id}-{ctx.attempt}-{i}", str(os.getpid()))
        if i == 0 and ctx.attempt == 1:
            t0 = time.monotonic()
            while time.monotonic() - t0 < payload.pause_s:
                if not payload.busy:
                    ctx.progress(0.5, "paused")
                time.sleep(0.05)
    return {"attempt": ctx.attempt, "pid": os.getpid(), "artifacts": shas}


@register("timeout", payload=Free, max_attempts=1, timeout_s=0.3)
def timeout(ctx: JobContext, payload: Free) -> Result:
    while True:
        ctx.progress(0.5, "spinning")
        time.sleep(0.02)


class LoadPayload(BaseModel):
    model_config = ConfigDict(extra="forbid")
    cell: dict[str, object] | None = None


@register("load", payload=LoadPayload, max_attempts=1)
def load(ctx: JobContext, payload: LoadPayload) -> Result:
    ref = ctx.resources["cell"]
    pinned = None
    if payload.cell is not None:
        r = payload.cell["$ref"]
        assert isinstance(r, dict)
        pinned = ctx.load_resource("cell", str(r["id"]))["version"]
    return {"loaded": ctx.load_resource(ref["kind"], ref["id"]), "pinned": pinned}
