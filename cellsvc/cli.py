"""``cellsvc`` command line: serve, worker, db upgrade|current, token create|list|revoke,
demo, plan, job.

Configuration comes from ``CELLSVC_*`` environment variables (cellsvc.settings); flags
override them.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

# The planning core does many tiny matrix products; multi-threaded OpenBLAS makes them
# ~15x slower on small machines and oversubscribes the cores of N worker processes.
# Must be set before numpy loads; an explicit setting by the operator wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from pydantic import ValidationError

from cellsvc.errors import CellsvcError
from cellsvc.settings import Settings


def _settings(args: argparse.Namespace, **extra: Any) -> Settings:
    over: dict[str, Any] = {k: v for k, v in extra.items() if v is not None}
    if getattr(args, "db", None):
        over["database_url"] = args.db
    return Settings(**over)


def _die(msg: str, code: int = 2) -> int:
    print(f"cellsvc: error: {msg}", file=sys.stderr)
    return code


# ---------------------------------------------------------------- commands


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    s = _settings(args, host=args.host, port=args.port, api_workers=args.workers)
    logging.basicConfig(level=s.log_level, format="%(asctime)s %(levelname)s %(message)s")
    workers = s.api_workers
    if workers == 1:
        from cellsvc.api.app import create_app

        app = create_app(s)  # refuses an un-migrated database before binding the port
        uvicorn.run(app, host=s.host, port=s.port, log_level=s.log_level.lower(),
                    workers=1, access_log=args.access_log)
        return 0
    # N processes (uvicorn's supervisor, one shared socket): each child builds its own app
    # from the environment, so the flags travel as CELLSVC_* variables. The API is
    # stateless; token revocation reaches every process within the 1 s cache bound.
    from cellsvc.store.db import make_engine
    from cellsvc.store.migrate import ensure_migrated

    eng = make_engine(s.database_url)
    try:
        ensure_migrated(eng)  # refuse before binding, as with one process
    finally:
        eng.dispose()
    os.environ["CELLSVC_DATABASE_URL"] = s.database_url
    os.environ["CELLSVC_HOST"], os.environ["CELLSVC_PORT"] = s.host, str(s.port)
    uvicorn.run("cellsvc.api.app:create_app", factory=True, host=s.host, port=s.port,
                log_level=s.log_level.lower(), workers=workers, access_log=args.access_log)
    return 0


def cmd_worker(args: argparse.Namespace) -> int:
    from cellsvc.queue.worker import run_workers
    from cellsvc.store.db import make_engine
    from cellsvc.store.migrate import ensure_migrated

    s = _settings(args, worker_concurrency=args.concurrency, lease_seconds=args.lease_seconds)
    logging.basicConfig(level=s.log_level, format="%(asctime)s %(levelname)s %(message)s")
    eng = make_engine(s.database_url)
    try:
        ensure_migrated(eng)
    finally:
        eng.dispose()
    return run_workers(s, s.worker_concurrency)


def cmd_db(args: argparse.Namespace) -> int:
    from sqlalchemy.exc import OperationalError

    from cellsvc.store import migrate
    from cellsvc.store.db import make_engine

    s = _settings(args)
    # Exit codes (the systemd units rely on them): 0 at head, 1 not migrated, 2 the
    # database cannot be reached (or another error).
    try:
        if args.db_cmd == "upgrade":
            migrate.upgrade(s.database_url, args.revision)
        eng = make_engine(s.database_url)
        try:
            cur, head = migrate.current_revision(eng), migrate.head_revision()
        finally:
            eng.dispose()
    except OperationalError as exc:
        msg = str(exc.orig if exc.orig is not None else exc).strip().splitlines()
        return _die(f"cannot reach the database: {msg[0] if msg else type(exc).__name__}")
    print(f"database revision: {cur or '(empty)'} (code head: {head})")
    if cur != head:
        print("not migrated: run `cellsvc db upgrade`", file=sys.stderr)
        return 1
    return 0


def cmd_token(args: argparse.Namespace) -> int:
    from cellsvc.queue.core import Queue
    from cellsvc.store import repo, tokens
    from cellsvc.store.migrate import ensure_migrated

    s = _settings(args)
    q = Queue(s)
    try:
        ensure_migrated(q.engine)
        if args.token_cmd == "list":
            with q.read_session() as ss:
                rows = tokens.list_tokens(ss, args.workspace)
            if args.json:
                print(json.dumps(rows, indent=1))
            else:
                print(f"{'id':16}  {'workspace':16}  {'state':8}  {'scopes':18}  "
                      f"{'expires (UTC)':19}  name")
                for r in rows:
                    exp = (time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(r["expires_at"]))
                           if r["expires_at"] else "never")
                    print(f"{r['id']:16}  {r['workspace'][:16]:16}  {r['state']:8}  "
                          f"{' '.join(r['scopes']):18}  {exp:19}  {r['name'] or ''}")
            return 0
        if args.token_cmd == "revoke":
            with q.session() as ss:
                t = tokens.revoke_token(ss, args.token_id)
                repo.audit(ss, t["workspace"], None, "token.revoke", t["id"])
            # API processes cache token lookups for at most 1 s.
            print(f"revoked token {t['id']} (workspace {t['workspace']}); API processes stop "
                  "accepting it within 1 s")
            return 0
        scopes = sorted({x.strip() for sc in args.scope for x in sc.split(",") if x.strip()})
        with q.session() as ss:
            t = repo.create_token(ss, args.workspace, scopes, args.name,
                                  expires_in_s=args.expires_in)
        exp = (time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(t["expires_at"]))
               if t["expires_at"] else "never")
        print(f"token id:   {t['id']}\nworkspace:  {t['workspace']}\nscopes:     "
              f"{' '.join(t['scopes'])}\nexpires:    {exp}\n", file=sys.stderr)
        print(t["token"])  # stdout: just the secret, for scripts
        return 0
    finally:
        q.engine.dispose()


# ---------------------------------------------------------------- demo


class Demo:
    """Embedded service for ``cellsvc demo``: SQLite, in-process worker thread, one token.

    ``submit(job_type, payload, resources=None) -> job_id``: ``resources`` maps a role to
    either a reference ``{"kind", "id", "version"?}``, a new resource ``{"kind", "body",
    "name"?}``, or a mesh ``{"kind": "workpiece", "data": bytes, "filename": "x.stl",
    "units": "mm"}``. ``wait(job_id) -> job dict`` prints progress, and writes the job's
    artifacts to ``out/artifacts/<type>-<id8>/`` (the dict gets ``artifacts_dir``).
    """

    def __init__(self, out: Path, db: str | None) -> None:
        from cellsvc.queue.core import Queue
        from cellsvc.queue.registry import load_handlers
        from cellsvc.queue.worker import Worker
        from cellsvc.store import migrate, repo

        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        url = db or f"sqlite:///{(out / 'cellsvc.db').resolve()}"
        migrate.upgrade(url)
        self.settings = Settings(database_url=url, poll_interval_s=0.05, lease_seconds=60)
        self.types = load_handlers(self.settings.handler_modules)
        self.queue = Queue(self.settings)
        with self.queue.session() as s:
            self.token = repo.create_token(s, "demo", ["admin"], "demo")
        self._last: dict[str, str] = {}
        self.worker = Worker(self.queue, on_progress=self._progress)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.worker.run, args=(self.stop,), daemon=True)
        self.thread.start()

    def _progress(self, job: dict[str, Any], fraction: float, message: str) -> None:
        line = f"  [{job['type']} {job['id'][:8]}] {fraction * 100:5.1f}%  {message}"
        if self._last.get(job["id"]) != line:
            self._last[job["id"]] = line
            print(line, flush=True)

    def _resource(self, s: Any, role: str, spec: dict[str, Any]) -> dict[str, Any]:
        from cellsvc.api.resources import MESH_TYPES, check_mesh_upload, validate_body
        from cellsvc.store import repo

        kind = spec.get("kind")
        if "id" in spec:
            return {k: spec[k] for k in ("kind", "id", "version") if k in spec}
        name = spec.get("name", role)
        if kind == "workpiece" and "data" in spec:
            fn = spec.get("filename", "mesh.stl")
            ext = fn.rsplit(".", 1)[-1].lower()
            units = spec.get("units", "mm")
            stats = check_mesh_upload(spec["data"], ext, units)
            sha = repo.put_artifact(s, "demo", spec["data"], name=fn, content_type=MESH_TYPES[ext])
            body = {"artifact": sha, "file_type": ext, "filename": fn, "units": units,
                    "bytes": len(spec["data"]), "stats": stats}
        else:
            body = validate_body(str(kind), spec["body"])
        d = repo.create_resource(s, "demo", str(kind), name, body)
        return {"kind": d["kind"], "id": d["id"], "version": d["version"]}

    def submit(self, job_type: str, payload: dict[str, Any],
               resources: dict[str, dict[str, Any]] | None = None) -> str:
        with self.queue.session() as s:
            refs = {r: self._resource(s, r, spec) for r, spec in (resources or {}).items()}
            job, created = self.queue.submit(s, "demo", job_type, payload, resources=refs)
            if created:
                from cellsvc.audit.snapshot import record_submission

                record_submission(s, job, self.token["id"])
        print(f"submitted {job_type} job {job['id']}", flush=True)
        return str(job["id"])

    def wait(self, job_id: str, timeout_s: float | None = None) -> dict[str, Any]:
        from cellsvc.naming import safe_name
        from cellsvc.store import repo

        t0 = time.monotonic()
        while True:
            job = self.queue.job(job_id)
            if job["state"] in repo.TERMINAL_STATES:
                break
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"job {job_id} still {job['state']} after {timeout_s} s")
            time.sleep(0.05)
        d = self.out / "artifacts" / f"{job['type']}-{job_id[:8]}"
        with self.queue.session() as s:
            arts = repo.list_job_artifacts(s, job_id)
            if arts:
                d.mkdir(parents=True, exist_ok=True)
            for a in arts:
                # safe_name again: names stored by older versions were not sanitised
                (d / safe_name(a["name"])).write_bytes(repo.get_artifact_bytes(s, a["sha256"]))
        job["artifacts_dir"] = str(d) if arts else None
        err = job["error"] or {}
        print(f"job {job_id} {job['state']} in {time.monotonic() - t0:.1f} s"
              + (f": {err.get('type')}: {err.get('message')}" if job["state"] != "succeeded"
                 else "") + (f"; {len(arts)} artifact(s) in {d}" if arts else ""), flush=True)
        return job

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=30)
        self.queue.engine.dispose()


def cmd_demo(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    out = Path(args.out)
    demo = Demo(out, args.db)
    print(f"cellsvc demo: database {demo.settings.database_url}\n"
          f"job types: {', '.join(demo.types)}\nworkspace 'demo', admin token: "
          f"{demo.token['token']}", flush=True)
    rc = 0
    try:
        try:
            pipeline = importlib.import_module("cellsvc.pipeline")
        except ModuleNotFoundError as exc:
            if exc.name != "cellsvc.pipeline":
                raise
            pipeline = None
        run_demo = getattr(pipeline, "run_demo", None)
        if run_demo is None:
            print("cellsvc.pipeline.run_demo is not available yet: running an echo job end to "
                  "end instead", flush=True)
            job = demo.wait(demo.submit("echo", {"hello": "cellsvc"}))
            (out / "echo-result.json").write_text(__import__("json").dumps(job["result"]))
            rc = 0 if job["state"] == "succeeded" else 1
        else:
            res = run_demo(demo.submit, demo.wait, out)
            rc = 1 if res is False else 0
    finally:
        demo.close()
    print(f"\noutputs are in {out.resolve()}\n  database: {demo.settings.database_url}\n"
          f"  serve them: cellsvc serve --db '{demo.settings.database_url}'  "
          f"(token above)", flush=True)
    return rc


# ---------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cellsvc", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    def db_flag(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--db", help="database URL (overrides CELLSVC_DATABASE_URL)")

    sp = sub.add_parser("serve", help="run the HTTP API")
    db_flag(sp)
    sp.add_argument("--host")
    sp.add_argument("--port", type=int)
    sp.add_argument("--access-log", action="store_true")
    sp.add_argument("--workers", type=int, default=None,
                    help="API processes (uvicorn workers; default CELLSVC_API_WORKERS or 1)")
    sp.set_defaults(fn=cmd_serve)

    sp = sub.add_parser("worker", help="run N worker processes")
    db_flag(sp)
    sp.add_argument("--concurrency", "-c", type=int)
    sp.add_argument("--lease-seconds", type=float)
    sp.set_defaults(fn=cmd_worker)

    sp = sub.add_parser("db", help="database migrations")
    dsub = sp.add_subparsers(dest="db_cmd", required=True)
    up = dsub.add_parser("upgrade", help="migrate to the newest schema")
    db_flag(up)
    up.add_argument("--revision", default="head")
    cur = dsub.add_parser("current", help="show the schema revision")
    db_flag(cur)
    sp.set_defaults(fn=cmd_db)

    sp = sub.add_parser("token", help="API tokens")
    tsub = sp.add_subparsers(dest="token_cmd", required=True)
    tc = tsub.add_parser("create", help="create a token (prints the secret once)")
    db_flag(tc)
    tc.add_argument("--workspace", required=True)
    tc.add_argument("--scope", action="append", required=True,
                    help="read, submit or admin (repeat or comma-separate)")
    tc.add_argument("--name")
    tc.add_argument("--expires-in", type=float, metavar="SECONDS",
                    help="lifetime in seconds (default: until revoked)")
    tl = tsub.add_parser("list", help="list tokens (ids, scopes, state; never secrets)")
    db_flag(tl)
    tl.add_argument("--workspace", help="only this workspace")
    tl.add_argument("--json", action="store_true", help="JSON instead of a table")
    tr = tsub.add_parser("revoke", help="revoke a token by id (effective within 1 s)")
    db_flag(tr)
    tr.add_argument("token_id")
    sp.set_defaults(fn=cmd_token)

    sp = sub.add_parser("demo", help="run the main job end to end on embedded SQLite")
    sp.add_argument("--out", default="demo-out")
    sp.add_argument("--db", help="database URL (default: SQLite file in --out)")
    sp.set_defaults(fn=cmd_demo)

    from cellsvc.cli_workflow import register

    register(sub)  # plan, job submit|status|wait|fetch|rerun
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except CellsvcError as exc:
        return _die(exc.message)
    except ValidationError as exc:  # bad CELLSVC_* variable or flag value
        errs = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        return _die(f"invalid configuration: {errs}")
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
