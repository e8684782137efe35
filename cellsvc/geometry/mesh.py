"""Workpiece mesh import with checks and repairs (STL, OBJ, PLY, GLB/GLTF, OFF via trimesh;
STEP via OpenCASCADE (cascadio), tessellated to a chordal tolerance).

``load_mesh`` returns a ``trimesh.Trimesh`` in METRES. Its check/repair report is in
``mesh.metadata["cellsvc_report"]`` (also returned by :func:`mesh_report`):

- rejected with InvalidInput(field="mesh"): unreadable data, no faces, NaN/inf vertices,
  face indices out of range, more than ``max_faces`` faces;
- fixed and reported: duplicate vertices merged, degenerate (zero-area or repeated-index)
  faces removed, duplicate faces removed, unreferenced vertices removed, inconsistent
  winding fixed and normals pointed outwards (for watertight meshes);
- reported only: watertightness after repair, number of connected bodies, boundary edges
  (holes are NOT filled: that would invent geometry), a units warning when the size looks
  implausible for the stated units.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from cellsvc.errors import InvalidInput
from cellsvc.files import check_local_file
from cellsvc.units import LENGTH_UNITS

MAX_FACES = 2_000_000
MAX_WINDING_FIX_FACES = 300_000  # trimesh.repair.fix_winding walks the faces in Python
UNIT_SCALE = LENGTH_UNITS  # metres per file unit (cellsvc.units)
FILE_TYPES = ("stl", "obj", "ply", "glb", "gltf", "off", "step", "stp")
STEP_TYPES = ("step", "stp")
# Chordal tolerance of STEP tessellation: max distance of a triangle from the exact surface.
DEFAULT_STEP_TOLERANCE_MM = 0.05
STEP_ANGULAR_TOLERANCE_RAD = 0.5


def step_to_mesh(data: bytes, chordal_tolerance_mm: float = DEFAULT_STEP_TOLERANCE_MM,
                 angular_tolerance_rad: float = STEP_ANGULAR_TOLERANCE_RAD) -> trimesh.Trimesh:
    """Tessellate STEP (AP203/AP214/AP242) B-rep data with OpenCASCADE (via ``cascadio``)
    into a triangle mesh in METRES: the STEP file declares its own length unit, OpenCASCADE
    converts it. ``chordal_tolerance_mm`` bounds the distance of each triangle from the exact
    surface (OCC's linear deflection, absolute, in mm)."""
    if not (0 < chordal_tolerance_mm <= 100):
        raise InvalidInput("chordal tolerance must be in (0, 100] mm",
                           field="chordal_tolerance_mm")
    try:
        import cascadio
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise InvalidInput(f"STEP needs the cascadio package: {exc}", field="file_type") from exc
    glb = cascadio.to_glb_bytes(bytes(data), cascadio.FileType.STEP,
                                tol_linear=float(chordal_tolerance_mm),
                                tol_angular=float(angular_tolerance_rad), use_parallel=False)
    if not glb:
        raise InvalidInput("could not read the STEP data (OpenCASCADE found no shape)",
                           field="mesh")
    m = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh", process=False)
    if isinstance(m, trimesh.Scene):
        geoms = [g for g in m.geometry.values() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise InvalidInput("STEP file contains no solid or surface", field="mesh")
        m = trimesh.util.concatenate(geoms)
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise InvalidInput("STEP file contains no solid or surface", field="mesh")
    return m


def _read(source: Any, file_type: str | None, step_tol: float = DEFAULT_STEP_TOLERANCE_MM
          ) -> trimesh.Trimesh:
    if isinstance(source, trimesh.Trimesh):
        return source.copy()
    kw: dict[str, Any] = {"force": "mesh", "process": False}
    try:
        if isinstance(source, (bytes, bytearray, memoryview)):
            file_type = file_type or sniff_file_type(bytes(source))
            if file_type is None:
                raise InvalidInput("cannot tell the mesh format from the bytes; give file_type "
                                   f"(one of {FILE_TYPES})", field="file_type")
            if file_type in STEP_TYPES:
                return step_to_mesh(bytes(source), step_tol)
            loaded = trimesh.load(io.BytesIO(bytes(source)), file_type=file_type, **kw)
        elif isinstance(source, (str, os.PathLike)):
            check_local_file("mesh", "a mesh file path")
            p = Path(source)
            try:
                exists = p.is_file()
            except OSError:  # e.g. file contents passed as a str: name too long
                exists = False
            if not exists:
                raise InvalidInput(f"mesh file {str(p)[:200]!r} does not exist (pass file "
                                   "contents as bytes with file_type)", field="mesh")
            ft = file_type or p.suffix.lstrip(".").lower()
            if ft not in FILE_TYPES:
                raise InvalidInput(f"unsupported mesh file type {ft!r}; use {FILE_TYPES}",
                                   field="file_type")
            if ft in STEP_TYPES:
                return step_to_mesh(p.read_bytes(), step_tol)
            loaded = trimesh.load(str(p), file_type=ft, **kw)
        elif hasattr(source, "read"):
            if file_type is None:
                raise InvalidInput("file_type is required for a file object",
                                   field="file_type")
            loaded = trimesh.load(source, file_type=file_type, **kw)
        else:
            raise InvalidInput(
                f"mesh must be a path, bytes, a file object or a trimesh.Trimesh, got "
                f"{type(source).__name__}", field="mesh")
    except InvalidInput:
        raise
    except Exception as exc:  # trimesh raises many types on corrupt files
        if isinstance(exc, ImportError):
            # trimesh imports optional decoders lazily on odd bytes; "No module named ..."
            # says nothing about the file and leaks the server's set-up.
            raise InvalidInput(f"cannot read mesh: not a valid {file_type or 'mesh'} file",
                               field="mesh") from None
        raise InvalidInput(f"cannot read mesh: {type(exc).__name__}: {str(exc)[:200]}",
                           field="mesh") from exc
    if isinstance(loaded, trimesh.Scene):  # force="mesh" normally concatenates
        geoms = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise InvalidInput("mesh file contains no triangle mesh", field="mesh")
        loaded = trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh):
        raise InvalidInput(f"mesh file did not give a triangle mesh ({type(loaded).__name__})",
                           field="mesh")
    return loaded


def sniff_file_type(data: bytes) -> str | None:
    """Mesh format from the content: PLY/GLB magic, binary STL size, ASCII STL/OBJ/OFF."""
    head = data[:512]
    if head.lstrip().startswith(b"ISO-10303-21"):
        return "step"
    if head.startswith(b"ply"):
        return "ply"
    if head.startswith(b"glTF"):
        return "glb"
    if len(data) >= 84:
        n = int.from_bytes(data[80:84], "little")
        if len(data) == 84 + 50 * n and n > 0:
            return "stl"
    text = head.lstrip().lower()
    if text.startswith(b"solid") and b"facet" in data[:4096].lower():
        return "stl"
    if text.startswith(b"off"):
        return "off"
    for line in head.splitlines():
        if line.startswith((b"v ", b"f ", b"vn ", b"o ", b"mtllib")):
            return "obj"
    return None


PLAUSIBLE_EXTENT = (1e-3, 5.0)  # m: largest bounding-box edge of a workpiece


def load_mesh(
    source: str | os.PathLike | bytes | Any,
    units: str = "mm",
    file_type: str | None = None,
    max_faces: int = MAX_FACES,
    repair: bool = True,
    force: bool = False,
    chordal_tolerance_mm: float = DEFAULT_STEP_TOLERANCE_MM,
) -> trimesh.Trimesh:
    """Load, check, repair and scale a workpiece mesh to metres (see module doc).

    ``units`` states the units of the FILE ("mm", "m", "cm", "in"); there is no guessing,
    but a size outside ``PLAUSIBLE_EXTENT`` (1 mm .. 5 m after scaling: a part in mm
    declared as m is 1000x too big) is refused unless ``force=True`` confirms it.
    STEP (``.step``/``.stp``, tessellated by OpenCASCADE with ``chordal_tolerance_mm``)
    declares its own length unit, so ``units`` does not apply to it.
    """
    if units not in UNIT_SCALE:
        raise InvalidInput(f"units must be one of {sorted(UNIT_SCALE)}, got {units!r}",
                           field="units")
    if file_type is not None:
        file_type = file_type.lower().lstrip(".")
        if file_type not in FILE_TYPES:
            raise InvalidInput(f"unsupported file_type {file_type!r}; use {FILE_TYPES}",
                               field="file_type")
    is_step = file_type in STEP_TYPES or (
        file_type is None and (
            (isinstance(source, (str, os.PathLike)) and str(source).lower().endswith(
                (".step", ".stp")))
            or (isinstance(source, (bytes, bytearray, memoryview))
                and sniff_file_type(bytes(source)) == "step")))
    m = _read(source, file_type, chordal_tolerance_mm)
    if is_step:
        units = "m"  # tessellated into metres from the file's own unit
    V = np.asarray(m.vertices, dtype=float)
    F = np.asarray(m.faces)
    if len(F) == 0 or len(V) == 0:
        raise InvalidInput("mesh has no faces", field="mesh")
    if len(F) > max_faces:
        raise InvalidInput(f"mesh has {len(F)} faces; the limit is {max_faces}", field="mesh")
    if not np.all(np.isfinite(V)):
        bad = int(np.nonzero(~np.all(np.isfinite(V), axis=1))[0][0])
        raise InvalidInput(f"mesh vertex {bad} is NaN or infinite", field=f"mesh.vertices[{bad}]")
    if F.min() < 0 or F.max() >= len(V):
        raise InvalidInput("mesh face indices out of range", field="mesh.faces")
    report: dict[str, Any] = {
        "units": units,
        "input_vertices": len(V),
        "input_faces": len(F),
        "fixed": [],
        "warnings": [],
    }
    if is_step:
        report["step"] = {"chordal_tolerance_mm": chordal_tolerance_mm,
                          "angular_tolerance_rad": STEP_ANGULAR_TOLERANCE_RAD,
                          "units": "declared by the STEP file"}
    ext = float(np.max(V.max(axis=0) - V.min(axis=0))) * UNIT_SCALE[units]
    lo, hi = PLAUSIBLE_EXTENT
    if not force and not lo <= ext <= hi:
        alt = [u for u, sc in UNIT_SCALE.items()
               if lo <= ext / UNIT_SCALE[units] * sc <= hi]
        raise InvalidInput(
            f"the mesh is {ext:.4g} m across with units={units!r}, outside the plausible "
            f"{lo:g}..{hi:g} m of a workpiece; check the units (plausible: {alt}) or confirm "
            "with force=True", field="units", details={"extent_m": ext, "units": units,
                                                       "plausible_units": alt})
    if not lo <= ext <= hi:
        report["warnings"].append(f"implausible size {ext:.4g} m accepted (force=True)")
    m = trimesh.Trimesh(V * UNIT_SCALE[units], F, process=False)
    if repair:
        _repair(m, report)
    if len(m.faces) == 0:
        raise InvalidInput("mesh has no usable (non-degenerate) faces", field="mesh")
    report.update(mesh_report(m))
    ext = float(np.max(m.extents))
    if ext < 1e-3:
        report["warnings"].append(
            f"largest extent is {ext * 1e3:.3g} mm: are the units ({units!r}) right?")
    elif ext > 20.0:
        report["warnings"].append(
            f"largest extent is {ext:.3g} m: are the units ({units!r}) right?")
    m.metadata["cellsvc_report"] = report
    return m


def _repair(m: trimesh.Trimesh, report: dict[str, Any]) -> None:
    fixed: list[str] = report["fixed"]
    n0 = len(m.vertices)
    m.merge_vertices()
    if len(m.vertices) < n0:
        fixed.append(f"merged {n0 - len(m.vertices)} duplicate vertices")
    report["watertight_before_repair"] = bool(m.is_watertight)  # after the vertex merge
    F = np.asarray(m.faces)
    # Degenerate: repeated index or (numerically) zero area.
    rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    scale = max(float(np.max(m.extents)), 1e-300)
    zero = np.asarray(m.area_faces) <= (1e-12 * scale) ** 2
    degen = rep | zero
    report["degenerate_faces"] = int(degen.sum())
    if degen.any():
        m.update_faces(~degen)
        fixed.append(f"removed {int(degen.sum())} degenerate faces")
    uniq = np.zeros(len(m.faces), dtype=bool)
    uniq[m.unique_faces()] = True
    report["duplicate_faces"] = int((~uniq).sum())
    if not uniq.all():
        m.update_faces(uniq)
        fixed.append(f"removed {int((~uniq).sum())} duplicate faces")
    n1 = len(m.vertices)
    m.remove_unreferenced_vertices()
    if len(m.vertices) < n1:
        fixed.append(f"removed {n1 - len(m.vertices)} unreferenced vertices")
    if len(m.faces) == 0:
        return
    was_consistent = bool(m.is_winding_consistent)
    if not was_consistent and len(m.faces) > MAX_WINDING_FIX_FACES:
        report["warnings"].append(
            f"inconsistent winding NOT fixed: {len(m.faces)} faces > {MAX_WINDING_FIX_FACES} "
            "(the traversal would take too long); fix it in a mesh tool")
    elif not was_consistent:
        trimesh.repair.fix_winding(m)
        if m.is_winding_consistent:
            fixed.append("fixed inconsistent face winding")
        else:
            report["warnings"].append("face winding could not be made consistent")
    if m.is_watertight and m.volume < 0:
        m.invert()
        fixed.append("inverted faces so normals point outwards")


def _bodies(m: trimesh.Trimesh) -> int:
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    adj = np.asarray(m.face_adjacency)
    n = len(m.faces)
    G = sp.coo_matrix((np.ones(len(adj)), (adj[:, 0], adj[:, 1])), shape=(n, n))
    return int(connected_components(G, directed=False)[0])


def mesh_report(m: trimesh.Trimesh) -> dict[str, Any]:
    """Checks of a (loaded or generated) mesh: counts, watertightness, defects left."""
    F = np.asarray(m.faces)
    edges = np.sort(np.asarray(m.edges), axis=1).astype(np.int64)
    _, counts = np.unique(edges[:, 0] * (int(edges.max()) + 1) + edges[:, 1],
                          return_counts=True)
    return {
        "vertices": len(m.vertices),
        "faces": len(F),
        "watertight": bool(m.is_watertight),
        "winding_consistent": bool(m.is_winding_consistent),
        "boundary_edges": int(np.sum(counts == 1)),
        "non_manifold_edges": int(np.sum(counts > 2)),
        "bodies": _bodies(m),
        "extents_m": [float(x) for x in m.extents],
        "area_m2": float(m.area),
        "volume_m3": float(m.volume) if m.is_watertight else None,
    }


def check_upload(data: bytes, file_type: str, units: str) -> dict[str, Any]:
    """An uploaded mesh checked by the worker's own loader and limits (:func:`load_mesh`:
    face cap, NaN/inf vertices, face indices, units), so the API accepts exactly what a job
    can load; returns summary stats in metres. Errors name ``file`` or ``units``."""
    try:
        # max_faces read here, not bound at import: the worker's limit, whatever it is now
        m = load_mesh(data, units=units, file_type=file_type, repair=False,
                      max_faces=MAX_FACES)
    except InvalidInput as exc:
        raise InvalidInput(exc.message, field="units" if exc.field == "units" else "file",
                           details=exc.details) from None
    m.merge_vertices()  # STL stores three vertices per face: merge for the topology stats
    v = np.asarray(m.vertices)
    lo, hi = v.min(axis=0), v.max(axis=0)
    watertight = bool(m.is_watertight)
    return {
        "vertices": len(v), "faces": len(m.faces),
        "bounds_m": [lo.tolist(), hi.tolist()], "extent_m": (hi - lo).tolist(),
        "area_m2": float(m.area), "watertight": watertight,
        "volume_m3": float(m.volume) if watertight else None,
    }
