"""The integrator's daily commands: ``cellsvc plan`` (the whole pipeline from files, no
server) and ``cellsvc job submit|status|wait|fetch|rerun`` (against a running server).

Exit codes: 0 done; 1 the plan (or job) failed — one line on stderr names the pose and the
reason; 2 bad input or an HTTP error (one line naming the field); 3 timeout or cancelled.
``job rerun --wait`` exits 1 when the rerun is not identical.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from cellsvc.errors import CellsvcError, InvalidInput

TARGETS = ("kuka_krl", "kuka_sunrise", "csv", "json")
MESH_EXT = ("stl", "obj", "ply", "glb", "step", "stp")


# ---------------------------------------------------------------- files


def read_structured(path: str | Path, field: str) -> Any:
    """A YAML (.yaml/.yml) or JSON file."""
    p = Path(path)
    if not p.is_file():
        raise InvalidInput(f"{field} file {str(p)!r} does not exist", field=field)
    text = p.read_text(encoding="utf-8")
    try:
        if p.suffix.lower() in (".yaml", ".yml"):
            import yaml

            return yaml.safe_load(text)
        return json.loads(text)
    except Exception as exc:
        raise InvalidInput(f"{field} file {p.name}: {exc}".splitlines()[0], field=field) from None


def read_cell(path: str | Path) -> dict[str, Any]:
    """A cell file: the API's cell body, or a resource request ``{"name", "body"}``."""
    d = read_structured(path, "cell")
    if isinstance(d, dict) and "body" in d and "robot" not in d:
        d = d["body"]
    if not isinstance(d, dict):
        raise InvalidInput("cell file must hold a mapping (the API's cell body)", field="cell")
    return d


def _pattern(spec: str) -> dict[str, Any]:
    if spec.startswith("generate:"):
        return {"generate": spec.split(":", 1)[1]}
    p = Path(spec)
    if not p.is_file():
        raise InvalidInput(f"pattern file {spec!r} does not exist (or use generate:NAME)",
                           field="pattern")
    if p.suffix.lower() == ".svg":
        return {"svg": p.read_text(encoding="utf-8")}
    d = read_structured(p, "pattern")
    return d if isinstance(d, dict) else {"polylines": d}


def _process(spec: str) -> Any:
    p = Path(spec)
    return read_structured(p, "process") if p.suffix.lower() in (".yaml", ".yml", ".json") \
        else spec


def _mesh_ext(path: str) -> str:
    ext = Path(path).suffix.lower().lstrip(".")
    if ext not in MESH_EXT:
        raise InvalidInput(f"workpiece must be one of {MESH_EXT} (by extension)",
                           field="workpiece")
    return ext


def build_payload(args: argparse.Namespace) -> dict[str, Any]:
    """The pipeline payload of the shared plan/submit flags (without cell and workpiece)."""
    if (args.pattern is None) == (args.poses is None):
        raise InvalidInput("give --pattern (with --workpiece) or --poses", field="pattern")
    payload: dict[str, Any] = {"name": args.name, "process": _process(args.process),
                               "planner": args.planner, "targets": args.target or ["kuka_krl"],
                               "timing": {"mode": args.timing}, "seed": args.seed}
    if getattr(args, "order", None):
        payload["order"] = args.order
    if args.projection:
        payload["projection"] = {"method": args.projection}
    if args.pattern is not None:
        if args.workpiece is None and getattr(args, "workpiece_id", None) is None:
            raise InvalidInput("--pattern needs --workpiece", field="workpiece")
        payload["pattern"] = _pattern(args.pattern)
    if getattr(args, "no_map", False):
        payload["feasibility_map"] = False
    return payload


def _poses(args: argparse.Namespace) -> Any:
    from cellsvc.geometry import load_poses

    return load_poses(args.poses, convention=args.convention, units=args.poses_units)


# ---------------------------------------------------------------- cellsvc plan


class _Bar:
    """tqdm progress bar on stderr, fed by the pipeline's progress(fraction, message)."""

    def __init__(self, quiet: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=100, file=sys.stderr, disable=quiet, unit="%", leave=True,
                        bar_format="{l_bar}{bar}| {n:.0f}% [{elapsed}] {postfix}")

    def __call__(self, fraction: float, message: str) -> None:
        n = round(fraction * 100)
        if n > self.bar.n:
            self.bar.update(n - self.bar.n)
        self.bar.set_postfix_str(message[:60], refresh=True)

    def close(self) -> None:
        self.bar.close()


def cmd_plan(args: argparse.Namespace) -> int:
    from cellsvc.pipeline import PipelineSpec, run_pipeline

    cell = read_cell(args.cell)
    payload = build_payload(args)
    payload["cell"] = cell
    blobs: dict[str, bytes] = {}
    if args.poses is not None:
        payload["path"] = _poses(args).model_dump(mode="json")
    if args.workpiece is not None and args.pattern is not None:
        ext = _mesh_ext(args.workpiece)
        data = Path(args.workpiece).read_bytes()
        if ext in ("step", "stp"):
            # the same tessellation the upload does, so CLI and service plan alike
            from cellsvc.geometry.mesh import step_to_mesh

            data = step_to_mesh(data, args.chordal_tolerance).export(file_type="stl")
            ext, args.units = "stl", "m"
        sha = hashlib.sha256(data).hexdigest()
        blobs[sha] = data
        payload["workpiece"] = {"artifact": sha, "file_type": ext, "units": args.units}
    try:
        spec = PipelineSpec.model_validate(payload)
    except Exception as exc:
        from pydantic import ValidationError

        if isinstance(exc, ValidationError):
            e = exc.errors()[0]
            loc = ".".join(str(x) for x in e.get("loc", ()))
            raise InvalidInput(f"{loc}: {e.get('msg')}", field=loc) from None
        raise
    bar = _Bar(args.quiet)
    try:
        out = run_pipeline(spec, progress=bar, get_artifact=blobs.__getitem__)
        bar(1.0, "done" if out.ok else "plan failed")
    finally:
        bar.close()
    dest = Path(args.out)
    for name, data in sorted(out.files.items()):
        f = dest / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(data)
    s = out.summary
    if not out.ok:
        fail = s.get("failure") or {}
        print(f"cellsvc: plan failed at pose {fail.get('pose_index')}: {fail.get('reason')}: "
              f"{fail.get('message')} (report: {dest / (spec.name + '_report.html')})",
              file=sys.stderr)
        return 1
    print(f"{spec.name}: {s['poses']} poses, planner {s['planner']}, cycle "
          f"{s.get('cycle_time_s')} s, min joint margin {s.get('min_joint_margin')}, plan "
          f"{s['plan_hash'][:12]} -> {len(out.files)} files in {dest}")
    return 0


# ---------------------------------------------------------------- cellsvc job


class _Api:
    def __init__(self, args: argparse.Namespace) -> None:
        import httpx

        token = os.environ.get(args.token_env, "")
        if not token:
            raise InvalidInput(f"set the API token in ${args.token_env}", field="token")
        self.c = httpx.Client(base_url=args.url.rstrip("/"), timeout=60.0,
                              headers={"Authorization": f"Bearer {token}"})

    def call(self, method: str, path: str, **kw: Any) -> Any:
        import httpx

        try:
            r = self.c.request(method, path, **kw)
        except httpx.HTTPError as exc:
            raise InvalidInput(f"{method} {path}: {type(exc).__name__}: {exc}",
                               field="url") from None
        if r.status_code >= 400:
            try:
                p = r.json()
                msg = p.get("detail") or p.get("title") or r.text
                field = p.get("field")
            except ValueError:
                msg, field = r.text[:300], None
            raise InvalidInput(f"{method} {path}: HTTP {r.status_code}: "
                               f"{(field + ': ') if field else ''}{msg}", field=field)
        return r


def cmd_job_submit(args: argparse.Namespace) -> int:
    api = _Api(args)
    payload = build_payload(args)
    resources: dict[str, Any] = {}
    if args.cell_id:
        resources["cell"] = {"kind": "cell", "id": args.cell_id}
    elif args.cell:
        body = read_cell(args.cell)
        cell = api.call("POST", "/v1/cells", json={"name": str(body.get("name", "cell")),
                                                   "body": body}).json()
        resources["cell"] = {"kind": "cell", "id": cell["id"]}
        print(f"cell {cell['id']} version {cell['version']}", file=sys.stderr)
    else:
        raise InvalidInput("give --cell FILE or --cell-id", field="cell")
    if args.workpiece_id:
        resources["workpiece"] = {"kind": "workpiece", "id": args.workpiece_id}
    elif args.workpiece and args.pattern is not None:
        ext = _mesh_ext(args.workpiece)
        p = Path(args.workpiece)
        wp = api.call("POST", "/v1/workpieces",
                      data={"name": p.stem, "units": args.units,
                            "chordal_tolerance_mm": str(args.chordal_tolerance)},
                      files={"file": (p.name, p.read_bytes(), f"model/{ext}")}).json()
        resources["workpiece"] = {"kind": "workpiece", "id": wp["id"]}
        print(f"workpiece {wp['id']} mesh {wp['body']['artifact'][:12]}", file=sys.stderr)
    if args.poses is not None:
        path = api.call("POST", "/v1/paths", json={"name": Path(args.poses).stem,
                                                   "body": _poses(args).model_dump(mode="json")}
                        ).json()
        resources["path"] = {"kind": "path", "id": path["id"]}
    headers = {"Idempotency-Key": args.idempotency_key} if args.idempotency_key else {}
    job = api.call("POST", "/v1/jobs", headers=headers,
                   json={"type": "pipeline", "payload": payload,
                         "resources": resources}).json()
    print(job["id"])
    if args.wait:
        return _wait(api, job["id"], args.timeout, args.quiet)
    return 0


def _line(job: dict[str, Any]) -> str:
    err = job.get("error") or {}
    summ = (job.get("result") or {}).get("summary") or {}
    extra = ""
    if job["state"] == "succeeded" and summ:
        extra = (f" planner={summ.get('planner')} poses={summ.get('poses')} "
                 f"cycle_time_s={summ.get('cycle_time_s')} plan_hash={summ.get('plan_hash')}")
    elif err:
        extra = f" {err.get('type')}: {err.get('message')}"
    return (f"{job['id']} {job['type']} {job['state']} {job['progress'] * 100:.0f}% "
            f"{job.get('progress_message') or ''}".rstrip() + extra)


def cmd_job_status(args: argparse.Namespace) -> int:
    api = _Api(args)
    job = api.call("GET", f"/v1/jobs/{args.job}").json()
    print(json.dumps(job, indent=2) if args.json else _line(job))
    return 0


def _wait(api: _Api, job_id: str, timeout: float, quiet: bool) -> int:
    from tqdm import tqdm

    bar = tqdm(total=100, file=sys.stderr, disable=quiet, unit="%",
               bar_format="{l_bar}{bar}| {n:.0f}% [{elapsed}] {postfix}")
    t0 = time.monotonic()
    try:
        while True:
            job = api.call("GET", f"/v1/jobs/{job_id}").json()
            n = round(job["progress"] * 100)
            if n > bar.n:
                bar.update(n - bar.n)
            bar.set_postfix_str(f"{job['state']} {job.get('progress_message') or ''}"[:60])
            if job["state"] in ("succeeded", "failed", "cancelled"):
                break
            if time.monotonic() - t0 > timeout:
                print(f"cellsvc: job {job_id} still {job['state']} after {timeout} s",
                      file=sys.stderr)
                return 3
            time.sleep(0.5)
    finally:
        bar.close()
    print(_line(job))
    if job["state"] == "failed":
        fail = ((job.get("error") or {}).get("details") or {}).get("failure") or {}
        if fail:
            print(f"cellsvc: plan failed at pose {fail.get('pose_index')}: "
                  f"{fail.get('reason')}: {fail.get('message')}", file=sys.stderr)
        return 1
    return 0 if job["state"] == "succeeded" else 3


def cmd_job_wait(args: argparse.Namespace) -> int:
    return _wait(_Api(args), args.job, args.timeout, args.quiet)


def cmd_job_fetch(args: argparse.Namespace) -> int:
    api = _Api(args)
    job = api.call("GET", f"/v1/jobs/{args.job}").json()
    items = api.call("GET", f"/v1/jobs/{args.job}/artifacts").json()["items"]
    paths = {a["sha256"]: a.get("path") for a in (job.get("result") or {}).get("artifacts", [])}
    dest = Path(args.out)
    for a in items:
        rel = paths.get(a["sha256"]) or a["name"]
        data = api.call("GET", a["url"]).content
        if hashlib.sha256(data).hexdigest() != a["sha256"]:
            raise InvalidInput(f"{a['name']}: downloaded bytes do not match sha256",
                               field="artifact")
        f = dest / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(data)
        print(f)
    return 0


def cmd_job_rerun(args: argparse.Namespace) -> int:
    api = _Api(args)
    job = api.call("POST", f"/v1/jobs/{args.job}/rerun").json()
    print(job["id"])
    if not args.wait:
        return 0
    rc = _wait(api, job["id"], args.timeout, args.quiet)
    if rc:
        return rc
    cmp_ = api.call("GET", f"/v1/jobs/{job['id']}").json()["result"]["comparison"]
    sw = cmp_["software"]
    print(f"identical: {'yes' if cmp_['identical'] else 'NO'}; plan hash "
          f"{'same' if cmp_['plan_hash']['same'] else 'differs'}; software "
          f"{sw['original'].get('cellsvc')} -> {sw['rerun'].get('cellsvc')}")
    for name, p in sorted(cmp_["programs"].items()):
        if not p["identical"]:
            print(f"  {name}: " + (f"only in the {p['only_in']}" if "only_in" in p
                                   else f"{p['changed_lines']} changed lines"))
    return 0 if cmp_["identical"] else 1


# ---------------------------------------------------------------- parser


def _plan_flags(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--workpiece", help="mesh file: STL, OBJ, PLY, GLB or STEP (.step/.stp)")
    sp.add_argument("--units", default="mm", choices=("mm", "m"),
                    help="units of the mesh file (STEP files declare their own)")
    sp.add_argument("--chordal-tolerance", type=float, default=0.05, metavar="MM",
                    help="STEP tessellation: max distance of a triangle from the surface")
    sp.add_argument("--pattern", help="SVG or JSON pattern file, or generate:NAME")
    sp.add_argument("--poses", help="pose list CSV/JSON (cellsvc.geometry.load_poses)")
    sp.add_argument("--convention", choices=("quat", "kuka"), help="pose convention")
    sp.add_argument("--poses-units", choices=("m", "mm"), help="pose position units")
    sp.add_argument("--projection", choices=("lscm", "parallel"))
    sp.add_argument("--process", default="drawing", help="preset name or a YAML/JSON file")
    sp.add_argument("--planner", default="auto", choices=("auto", "fast", "graph", "optimal"))
    sp.add_argument("--timing", default="process_speed",
                    choices=("process_speed", "time_optimal"))
    sp.add_argument("--target", action="append", choices=TARGETS,
                    help="output target (repeat; default kuka_krl)")
    sp.add_argument("--name", default="PART_1", help="program name")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--order", choices=("keep", "optimise"),
                    help="stroke order: keep (default) or optimise order and direction")
    sp.add_argument("--no-map", action="store_true", help="skip the feasibility map")
    sp.add_argument("--quiet", "-q", action="store_true", help="no progress bar")


def _server_flags(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--url", default=os.environ.get("CELLSVC_URL", "http://127.0.0.1:8000"),
                    help="server URL (default $CELLSVC_URL or http://127.0.0.1:8000)")
    sp.add_argument("--token-env", default="CELLSVC_TOKEN",
                    help="environment variable holding the API token")


def register(sub: Any) -> None:
    """Add ``plan`` and ``job`` to the ``cellsvc`` sub-commands."""
    sp = sub.add_parser("plan", help="plan one part from files (no server): programs + report")
    sp.add_argument("cell", help="cell file, YAML or JSON (the API's cell body)")
    _plan_flags(sp)
    sp.add_argument("-o", "--out", default="out", help="output folder")
    sp.set_defaults(fn=_guard(cmd_plan))

    sp = sub.add_parser("job", help="submit and follow jobs on a running server")
    jsub = sp.add_subparsers(dest="job_cmd", required=True)
    s = jsub.add_parser("submit", help="create the cell/workpiece resources and submit a "
                                       "pipeline job; prints the job id")
    s.add_argument("--cell", help="cell file (YAML/JSON), created as a new cell resource")
    s.add_argument("--cell-id", help="an existing cell resource instead")
    s.add_argument("--workpiece-id", help="an existing workpiece resource instead")
    s.add_argument("--idempotency-key")
    s.add_argument("--wait", action="store_true", help="wait until the job is done")
    s.add_argument("--timeout", type=float, default=600.0)
    _plan_flags(s)
    _server_flags(s)
    s.set_defaults(fn=_guard(cmd_job_submit))
    for name, fn, hlp in (("status", cmd_job_status, "one line: state, progress, result"),
                          ("wait", cmd_job_wait, "poll until done (exit 0 succeeded, 1 failed)"),
                          ("fetch", cmd_job_fetch, "download every artifact into --out"),
                          ("rerun", cmd_job_rerun, "re-plan from the job's snapshot")):
        s = jsub.add_parser(name, help=hlp)
        s.add_argument("job", help="job id")
        _server_flags(s)
        if name == "status":
            s.add_argument("--json", action="store_true", help="the whole job as JSON")
        if name in ("wait", "rerun"):
            s.add_argument("--timeout", type=float, default=600.0)
            s.add_argument("--quiet", "-q", action="store_true")
        if name == "rerun":
            s.add_argument("--wait", action="store_true",
                           help="wait and print the comparison (exit 1 if not identical)")
        if name == "fetch":
            s.add_argument("-o", "--out", default=".", help="output folder")
        s.set_defaults(fn=_guard(fn))


def _guard(fn: Any) -> Any:
    """One line on stderr for every expected error; exit 2 (bad input / HTTP error)."""

    def run(args: argparse.Namespace) -> int:
        try:
            return int(fn(args))
        except CellsvcError as exc:
            field = f"{exc.field}: " if getattr(exc, "field", None) and \
                not exc.message.startswith(str(exc.field)) else ""
            print(f"cellsvc: error: {field}{exc.message}", file=sys.stderr)
            return 2

    return run
