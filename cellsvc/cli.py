"""``cellsvc`` command line: serve, worker, db upgrade|current, token create|list|revoke,
maintenance purge, demo, plan, job.

Configuration comes from ``CELLSVC_*`` environment variables (cellsvc.settings); flags
override them.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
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


def __getattr__(name: str) -> object:
    # `cellsvc.cli.Demo` moved to cellsvc.demo; kept importable for older scripts.
    if name == "Demo":
        from cellsvc.demo import EmbeddedService

        return EmbeddedService
    raise AttributeError(name)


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
    if args.db_cmd == "wait":
        return _db_wait(s.database_url, args.timeout, args.interval)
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


def _db_wait(url: str, timeout: float, interval: float) -> int:
    """Poll the schema revision until it is this code's head (the API's own start check)."""
    import time

    from cellsvc.store import migrate
    from cellsvc.store.db import make_engine

    head = migrate.head_revision()
    t0 = time.monotonic()
    cur: str | None = None
    while True:
        eng = make_engine(url)
        try:
            cur = migrate.current_revision(eng)
        except Exception as exc:  # database not reachable yet: keep waiting
            cur = f"unreachable ({type(exc).__name__})"
        finally:
            eng.dispose()
        if cur == head:
            print(f"database at head {head}")
            return 0
        if time.monotonic() - t0 > timeout:
            return _die(f"database revision {cur} is not the code's head {head} after "
                        f"{timeout:g} s: run the migration (cellsvc db upgrade)", 1)
        time.sleep(interval)


def cmd_alive(args: argparse.Namespace) -> int:
    import os
    import time

    try:
        age = time.time() - os.stat(args.file).st_mtime
    except OSError:
        return _die(f"no alive file {args.file}", 1)
    if age > args.max_age:
        return _die(f"alive file {age:.0f} s old (max {args.max_age:g} s)", 1)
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


def cmd_demo(args: argparse.Namespace) -> int:
    from cellsvc.demo import EmbeddedService, run_demo

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    out = Path(args.out)
    demo = EmbeddedService(out, args.db)
    print(f"cellsvc demo: database {demo.settings.database_url}\n"
          f"job types: {', '.join(demo.types)}\nworkspace 'demo', admin token: "
          f"{demo.token['token']}", flush=True)
    try:
        ok = run_demo(demo.submit, demo.wait, out)
    finally:
        demo.close()
    print(f"\noutputs are in {out.resolve()}\n  database: {demo.settings.database_url}\n"
          f"  serve them: cellsvc serve --db '{demo.settings.database_url}'  "
          f"(token above)", flush=True)
    return 0 if ok else 1


def cmd_warm_up(args: argparse.Namespace) -> int:
    """Compile (first time) or load every planner kernel into numba's on-disk cache."""
    import os

    from cellsvc.planning.warmup import warm_up_all

    times = warm_up_all()
    where = os.environ.get("NUMBA_CACHE_DIR") or "next to the modules (NUMBA_CACHE_DIR unset)"
    print("kernels ready: " + ", ".join(f"{k} {v:.1f} s" for k, v in times.items())
          + f"; cache: {where}", flush=True)
    return 0


def cmd_maintenance(args: argparse.Namespace) -> int:
    """Retention: purge finished jobs (and their artifacts) older than the given age."""
    from cellsvc.queue.core import Queue
    from cellsvc.store.migrate import ensure_migrated

    s = _settings(args)
    days = args.older_than_days if args.older_than_days is not None else s.retention_days
    if days is None:
        return _die("give --older-than-days or set CELLSVC_RETENTION_DAYS")
    q = Queue(s)
    try:
        ensure_migrated(q.engine)
        n = q.purge(days * 86400.0)
    finally:
        q.engine.dispose()
    print(f"purged {n['jobs']} job(s), {n['workpiece_blobs']} deleted workpiece blob(s), "
          f"{n['blobs']} unreferenced blob(s) older than {days:g} days")
    return 0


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
    wt = dsub.add_parser("wait", help="wait until the schema is at this code's head "
                                      "(an init container: new pods start only after the "
                                      "release's migration)")
    db_flag(wt)
    wt.add_argument("--timeout", type=float, default=600.0, help="seconds (exit 1 after)")
    wt.add_argument("--interval", type=float, default=5.0)
    sp.set_defaults(fn=cmd_db)

    sp = sub.add_parser("alive", help="liveness of a worker: its alive file was touched "
                                      "within --max-age seconds (exit 0) or not (exit 1)")
    sp.add_argument("--file", required=True)
    sp.add_argument("--max-age", type=float, default=120.0)
    sp.set_defaults(fn=cmd_alive)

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

    sp = sub.add_parser("maintenance", help="retention and clean-up")
    msub = sp.add_subparsers(dest="maint_cmd", required=True)
    pg = msub.add_parser("purge", help="delete finished jobs and artifacts past retention")
    db_flag(pg)
    pg.add_argument("--older-than-days", type=float,
                    help="age of finished jobs to delete (default CELLSVC_RETENTION_DAYS)")
    sp.set_defaults(fn=cmd_maintenance)

    sp = sub.add_parser("warm-up", help="compile/load the planners' kernels into the cache "
                        "(once after install; NUMBA_CACHE_DIR)")
    sp.set_defaults(fn=cmd_warm_up)

    sp = sub.add_parser("demo", help="run the main job end to end on embedded SQLite")
    sp.add_argument("--out", default="demo-out")
    sp.add_argument("--db", help="database URL (default: SQLite file in --out)")
    sp.set_defaults(fn=cmd_demo)

    from cellsvc.cli_workflow import register

    register(sub)  # plan, job submit|status|wait|fetch|rerun
    from cellsvc.cli_calibration import register as register_calibrate

    register_calibrate(sub)  # calibrate tcp|base|register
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
