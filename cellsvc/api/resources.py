"""Versioned resource CRUD: robots (built-in library + custom), tools, workpieces (mesh
upload), cells, paths, process specs. Bodies are validated with the cellsvc.model schemas and
stored normalised (``model_dump(mode="json")``)."""

from __future__ import annotations

import io
from typing import Annotated, Any

from fastapi import APIRouter, Depends, File, Form, Header, Query, Request, Response, UploadFile
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError
from sqlalchemy.orm import Session

from cellsvc.api.deps import SESSION, Principal, require
from cellsvc.api.problems import validation_problem
from cellsvc.errors import InvalidInput, NotFound
from cellsvc.model import Cell, ManufacturingPath, ProcessSpec, RobotSpec, Tool
from cellsvc.store import repo
from cellsvc.units import LENGTH_UNITS

router = APIRouter()

MAX_MESH_FACES = 5_000_000
MESH_TYPES = {"stl": "model/stl", "obj": "model/obj", "ply": "application/ply",
              "glb": "model/gltf-binary"}
UNIT_SCALE = LENGTH_UNITS  # cellsvc.units

_ROBOT = TypeAdapter(Annotated[RobotSpec, Field(discriminator="kind")])
VALIDATORS: dict[str, Any] = {
    "robot": _ROBOT,
    "tool": TypeAdapter(Tool),
    "cell": TypeAdapter(Cell),
    "path": TypeAdapter(ManufacturingPath),
    "process": TypeAdapter(ProcessSpec),
}
PLURAL = {"robots": "robot", "tools": "tool", "cells": "cell", "paths": "path",
          "processes": "process"}


def builtin_robot_names() -> tuple[str, ...]:
    try:
        from cellsvc.kinematics.builtins import BUILTIN_NAMES
    except ImportError:  # kinematics package not installed/importable: the spec's names
        return ("kuka_kr8_r1620", "kuka_lbr_iiwa14_r820")
    return tuple(BUILTIN_NAMES)


def _builtin(name: str) -> dict[str, Any]:
    return {"id": f"builtin:{name}", "kind": "robot", "name": name, "version": 1,
            "latest_version": 1, "builtin": True, "created_at": None, "updated_at": None,
            "body": {"kind": "builtin", "name": name}}


class ResourceIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=128)
    body: dict[str, Any]


class ResourceOut(BaseModel):
    id: str
    kind: str
    name: str
    version: int
    latest_version: int
    created_at: float | None
    updated_at: float | None
    body: dict[str, Any]
    builtin: bool = False


class Page(BaseModel):
    items: list[ResourceOut]
    next_cursor: str | None


def validate_body(kind: str, body: dict[str, Any]) -> dict[str, Any]:
    try:
        model = VALIDATORS[kind].validate_python(body)
    except ValidationError:
        raise
    except InvalidInput as exc:  # validators that raise our own error
        raise InvalidInput(exc.message, field=f"body.{exc.field}" if exc.field else "body",
                           details=exc.details) from exc
    return TypeAdapter(type(model)).dump_python(model, mode="json")  # type: ignore[no-any-return]


def _out(d: dict[str, Any]) -> dict[str, Any]:
    return {**d, "builtin": False}


def _validated(kind: str, body: dict[str, Any], request: Request) -> Any:
    try:
        return validate_body(kind, body)
    except ValidationError as exc:
        return validation_problem(exc.errors(include_url=False), request.url.path, "body.")


def _add_routes(plural: str, kind: str) -> None:
    base = f"/v1/{plural}"

    def create(request: Request, response: Response, data: ResourceIn,
               p: Principal = Depends(require("submit")), s: Session = SESSION
               ) -> Any:
        body = _validated(kind, data.body, request)
        if not isinstance(body, dict):
            return body
        d = repo.create_resource(s, p.workspace, kind, data.name, body)
        repo.audit(s, p.workspace, p.token_id, f"{kind}.create", d["id"])
        response.headers["Location"] = f"{base}/{d['id']}"
        response.headers["ETag"] = f'"{d["version"]}"'
        return _out(d)

    if kind != "workpiece":  # workpieces are created by multipart upload (below)
        router.post(base, status_code=201, response_model=ResourceOut, tags=[plural],
                    name=f"create_{kind}")(create)

    @router.get(base, response_model=Page, tags=[plural], name=f"list_{kind}s")
    def list_(limit: int = Query(50, ge=1, le=200), cursor: str | None = None,
              name: str | None = Query(None, max_length=128),
              p: Principal = Depends(require("read")), s: Session = SESSION
              ) -> Any:
        items, nxt = repo.list_resources(s, p.workspace, kind, limit=limit, cursor=cursor,
                                         name=name)
        out = [_out(d) for d in items]
        if kind == "robot" and cursor is None:
            out = [_builtin(n) for n in builtin_robot_names() if name in (None, n)] + out
        return {"items": out, "next_cursor": nxt}

    @router.get(base + "/{rid}", response_model=ResourceOut, tags=[plural], name=f"get_{kind}")
    def get(rid: str, response: Response, version: int | None = Query(None, ge=1),
            p: Principal = Depends(require("read")), s: Session = SESSION) -> Any:
        if kind == "robot" and rid.startswith("builtin:"):
            if rid[8:] in builtin_robot_names() and version in (None, 1):
                return _builtin(rid[8:])
            raise NotFound(f"robot {rid} not found", field="id")
        d = repo.get_resource(s, p.workspace, kind, rid, version)
        response.headers["ETag"] = f'"{d["version"]}"'
        return _out(d)

    @router.get(base + "/{rid}/versions", tags=[plural], name=f"versions_{kind}")
    def versions(rid: str, p: Principal = Depends(require("read")),
                 s: Session = SESSION) -> Any:
        return {"items": repo.list_versions(s, p.workspace, kind, rid)}

    if kind == "workpiece":
        return

    @router.put(base + "/{rid}", response_model=ResourceOut, tags=[plural],
                name=f"update_{kind}")
    def put(rid: str, request: Request, response: Response, data: ResourceIn,
            if_match: str | None = Header(None),
            p: Principal = Depends(require("submit")), s: Session = SESSION) -> Any:
        _readonly(kind, rid)
        body = _validated(kind, data.body, request)
        if not isinstance(body, dict):
            return body
        d = repo.update_resource(s, p.workspace, kind, rid, data.name, body,
                                 expected_version=_etag(if_match))
        repo.audit(s, p.workspace, p.token_id, f"{kind}.update", f"{rid}@{d['version']}")
        response.headers["ETag"] = f'"{d["version"]}"'
        return _out(d)

    @router.delete(base + "/{rid}", status_code=204, tags=[plural], name=f"delete_{kind}")
    def delete(rid: str, p: Principal = Depends(require("submit")),
               s: Session = SESSION) -> Response:
        _readonly(kind, rid)
        repo.delete_resource(s, p.workspace, kind, rid)
        repo.audit(s, p.workspace, p.token_id, f"{kind}.delete", rid)
        return Response(status_code=204)


def _readonly(kind: str, rid: str) -> None:
    if kind == "robot" and rid.startswith("builtin:"):
        from starlette.exceptions import HTTPException

        raise HTTPException(405, "built-in robots are read-only; create a custom robot")


def _etag(v: str | None) -> int | None:
    if v is None:
        return None
    try:
        return int(v.strip().strip('W/').strip('"'))
    except ValueError:
        raise InvalidInput("If-Match must be a version ETag such as \"3\"",
                           field="If-Match") from None


for _plural, _kind in PLURAL.items():
    _add_routes(_plural, _kind)
_add_routes("workpieces", "workpiece")


# ---------------------------------------------------------------- workpieces (mesh upload)


def mesh_stats(data: bytes, file_type: str, scale: float) -> dict[str, Any]:
    import numpy as np
    import trimesh

    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=file_type, force="mesh",
                              process=True)
    except Exception as exc:  # trimesh raises many types on garbage input
        raise InvalidInput(f"could not read the {file_type.upper()} mesh: {exc}",
                           field="file") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InvalidInput("the file holds no triangles", field="file")
    if len(loaded.faces) > MAX_MESH_FACES:
        raise InvalidInput(f"mesh has {len(loaded.faces)} faces; the limit is {MAX_MESH_FACES}",
                           field="file")
    v = np.asarray(loaded.vertices) * scale
    if not np.all(np.isfinite(v)):
        raise InvalidInput("mesh vertices contain NaN or infinity", field="file")
    lo, hi = v.min(axis=0), v.max(axis=0)
    return {
        "vertices": len(v), "faces": len(loaded.faces),
        "bounds_m": [lo.tolist(), hi.tolist()], "extent_m": (hi - lo).tolist(),
        "area_m2": float(loaded.area) * scale**2,
        "watertight": bool(loaded.is_watertight),
        "volume_m3": float(loaded.volume) * scale**3 if loaded.is_watertight else None,
    }


def _read_upload(file: UploadFile, units: str) -> tuple[bytes, str, dict[str, Any]]:
    name = file.filename or "mesh"
    ext = name.rsplit(".", 1)[-1].lower() if "." in name else ""
    if ext not in MESH_TYPES:
        raise InvalidInput(f"mesh file type must be one of {sorted(MESH_TYPES)} (by extension)",
                           field="file")
    if units not in UNIT_SCALE:
        raise InvalidInput(f"units must be one of {sorted(UNIT_SCALE)}", field="units")
    data = file.file.read()
    if not data:
        raise InvalidInput("empty file", field="file")
    return data, ext, mesh_stats(data, ext, UNIT_SCALE[units])


def _store_mesh(s: Session, p: Principal, file: UploadFile, units: str) -> dict[str, Any]:
    data, ext, stats = _read_upload(file, units)
    sha = repo.put_artifact(s, p.workspace, data, name=file.filename or f"mesh.{ext}",
                            content_type=MESH_TYPES[ext])
    return {"artifact": sha, "file_type": ext, "filename": file.filename, "units": units,
            "bytes": len(data), "stats": stats}


@router.post("/v1/workpieces", status_code=201, response_model=ResourceOut, tags=["workpieces"])
def create_workpiece(response: Response, file: UploadFile = File(...),
                     name: str = Form(..., min_length=1, max_length=128),
                     units: str = Form("mm"),
                     p: Principal = Depends(require("submit")),
                     s: Session = SESSION) -> Any:
    body = _store_mesh(s, p, file, units)
    d = repo.create_resource(s, p.workspace, "workpiece", name, body)
    repo.audit(s, p.workspace, p.token_id, "workpiece.create", d["id"])
    response.headers["Location"] = f"/v1/workpieces/{d['id']}"
    return _out(d)


@router.put("/v1/workpieces/{rid}", response_model=ResourceOut, tags=["workpieces"])
def update_workpiece(rid: str, file: UploadFile = File(...),
                     name: str | None = Form(None, max_length=128), units: str = Form("mm"),
                     p: Principal = Depends(require("submit")),
                     s: Session = SESSION) -> Any:
    repo.get_resource(s, p.workspace, "workpiece", rid)  # 404 before reading the upload
    body = _store_mesh(s, p, file, units)
    return _out(repo.update_resource(s, p.workspace, "workpiece", rid, name, body))


@router.delete("/v1/workpieces/{rid}", status_code=204, tags=["workpieces"])
def delete_workpiece(rid: str, p: Principal = Depends(require("submit")),
                     s: Session = SESSION) -> Response:
    repo.delete_resource(s, p.workspace, "workpiece", rid)
    return Response(status_code=204)
