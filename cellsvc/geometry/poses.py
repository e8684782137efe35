"""Direct pose-list import (CSV/JSON) -> ManufacturingPath in the workpiece frame.

Conventions:
- ``"quat"``: x, y, z (metres, or ``units="mm"``) + unit quaternion qw, qx, qy, qz
  (scalar first). A quaternion whose norm is off by more than ``quat_tol`` is rejected
  (InvalidInput naming the row), within it is normalised.
- ``"kuka"``: X, Y, Z in mm and A, B, C in degrees, R = Rz(A) Ry(B) Rx(C), converted ONLY
  via :mod:`cellsvc.units`.

CSV: an optional header row names the columns (case-insensitive; quat: x,y,z,qw,qx,qy,qz,
aliases w/q0 for qw; kuka: x,y,z,a,b,c); without a header the columns are positional in
that order. An optional ``segment`` column groups consecutive rows into segments (a new
segment starts where its value changes), an optional ``kind`` column gives the segment kind
(process/approach/retract/transition). Blank lines and lines starting with ``#`` are skipped.
JSON: a list of objects with those keys or of positional lists, or {"convention": ...,
"units": ..., "poses": [...]}.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from cellsvc.errors import InvalidInput
from cellsvc.files import check_local_file, local_files_allowed
from cellsvc.model.path import MAX_PATH_POSES, ManufacturingPath, Segment
from cellsvc.transforms import make_transform, quat_to_matrix
from cellsvc.units import LENGTH_UNITS, kuka_frame_to_matrix

_COLS = {
    "quat": ("x", "y", "z", "qw", "qx", "qy", "qz"),
    "kuka": ("x", "y", "z", "a", "b", "c"),
}
_ALIASES = {"w": "qw", "q0": "qw", "q1": "qx", "q2": "qy", "q3": "qz", "segment_id": "segment"}
_KINDS = ("process", "approach", "retract", "transition")
_LEN = {u: LENGTH_UNITS[u] for u in ("m", "mm")}  # pose files: m or mm (cellsvc.units)


def _read_text(source: Any) -> tuple[str, str | None]:
    if isinstance(source, (bytes, bytearray)):
        return bytes(source).decode("utf-8", errors="replace"), None
    if isinstance(source, os.PathLike):
        check_local_file("poses", "a pose file path")
    if isinstance(source, os.PathLike) or (isinstance(source, str) and "\n" not in source
                                           and len(source) < 4096
                                           and local_files_allowed()):
        p = Path(source)
        try:
            is_file = p.is_file()
        except OSError:
            is_file = False
        if is_file:
            suf = p.suffix.lower().lstrip(".")
            return p.read_text(encoding="utf-8", errors="replace"), suf or None
        if isinstance(source, os.PathLike):
            raise InvalidInput(f"pose file {str(p)!r} does not exist", field="poses")
    if isinstance(source, str):
        return source, None
    raise InvalidInput(f"poses must be a path or text, got {type(source).__name__}",
                       field="poses")


def _rows_from_csv(text: str, cols: tuple[str, ...]) -> list[dict[str, Any]]:
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InvalidInput("pose list is empty", field="poses")
    dialect = csv.excel
    try:
        dialect = csv.Sniffer().sniff(lines[0], delimiters=",;\t ")  # type: ignore[assignment]
    except csv.Error:
        pass
    reader = list(csv.reader(io.StringIO("\n".join(lines)), dialect))
    first = [c.strip().lower() for c in reader[0]]
    header = None
    try:
        [float(c) for c in first if c]
    except ValueError:
        header = [_ALIASES.get(c, c) for c in first]
        reader = reader[1:]
    rows = []
    for i, r in enumerate(reader):
        vals = [c.strip() for c in r if c.strip() != ""] if header is None else r
        if header is None:
            rows.append({"__pos": vals, "__row": i})
        else:
            d = {h: (v.strip() if isinstance(v, str) else v) for h, v in zip(header, r,
                                                                             strict=False)}
            d["__row"] = i
            rows.append(d)
    if header is not None:
        missing = [c for c in cols if c not in header]
        if missing:
            raise InvalidInput(f"pose CSV header misses columns {missing} (have {header})",
                               field="poses.header")
    return rows


def _rows_from_json(text: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInput(f"invalid JSON pose list: {exc}", field="poses") from exc
    meta: dict[str, Any] = {}
    if isinstance(data, dict):
        meta = {k: data[k] for k in ("convention", "units") if k in data}
        data = data.get("poses")
    if not isinstance(data, list) or not data:
        raise InvalidInput("JSON pose list must be a non-empty list", field="poses")
    rows = []
    for i, r in enumerate(data):
        if isinstance(r, dict):
            d = {_ALIASES.get(k.lower(), k.lower()): v for k, v in r.items()}
        elif isinstance(r, list):
            d = {"__pos": r}
        else:
            raise InvalidInput(f"pose {i} must be an object or a list", field=f"poses[{i}]")
        d["__row"] = i
        rows.append(d)
    return rows, meta


def load_poses(
    source: str | os.PathLike | bytes,
    format: str | None = None,  # the public name in the issue
    convention: str | None = None,
    units: str | None = None,
    quat_tol: float = 1e-4,
) -> ManufacturingPath:
    """Read a pose list (see module doc) -> ManufacturingPath (poses H_P_M, metres).

    ``format`` "csv" or "json" (default: from the file suffix, else sniffed from the text);
    ``convention`` "quat" (default) or "kuka"; ``units`` for "quat": "m" (default) or "mm".
    """
    text, suffix = _read_text(source)
    fmt = format or suffix or ("json" if text.lstrip()[:1] in "[{" else "csv")
    if fmt not in ("csv", "json"):
        raise InvalidInput(f"format must be 'csv' or 'json', got {fmt!r}", field="format")
    meta: dict[str, Any] = {}
    if fmt == "json":
        rows, meta = _rows_from_json(text)
    conv = convention or meta.get("convention") or "quat"
    if conv not in _COLS:
        raise InvalidInput(f"convention must be 'quat' or 'kuka', got {conv!r}",
                           field="convention")
    cols = _COLS[conv]
    if fmt == "csv":
        rows = _rows_from_csv(text, cols)
    u = units or meta.get("units") or ("mm" if conv == "kuka" else "m")
    if conv == "kuka" and u != "mm":
        raise InvalidInput("KUKA frames are mm/deg; units must be 'mm'", field="units")
    if u not in _LEN:
        raise InvalidInput(f"units must be 'm' or 'mm', got {u!r}", field="units")
    if len(rows) > MAX_PATH_POSES:
        raise InvalidInput(f"{len(rows)} poses; the limit is {MAX_PATH_POSES}", field="poses")
    H = np.empty((len(rows), 4, 4))
    seg_keys: list[Any] = []
    kinds: list[str] = []
    for k, r in enumerate(rows):
        row = r["__row"]
        field = f"poses[{row}]"
        try:
            if "__pos" in r:
                vals = [float(v) for v in r["__pos"][: len(cols)]]
                if len(vals) < len(cols):
                    raise InvalidInput(f"row {row} has {len(vals)} values, needs {len(cols)} "
                                       f"({', '.join(cols)})", field=field)
                extra = r["__pos"][len(cols):]
                seg_keys.append(extra[0] if extra else 0)
                kinds.append("process")
            else:
                vals = [float(r[c]) for c in cols]
                seg_keys.append(r.get("segment", 0))
                kinds.append(str(r.get("kind", "process") or "process").strip().lower())
        except KeyError as exc:
            raise InvalidInput(f"row {row} misses {exc.args[0]!r}", field=field) from exc
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"row {row} has a non-numeric value", field=field) from exc
        v = np.asarray(vals, dtype=float)
        if not np.all(np.isfinite(v)):
            raise InvalidInput(f"row {row} has NaN or infinite values", field=field)
        if kinds[-1] not in _KINDS:
            raise InvalidInput(f"row {row}: kind must be one of {_KINDS}", field=f"{field}.kind")
        if conv == "kuka":
            H[k] = kuka_frame_to_matrix(v)
        else:
            try:
                R = quat_to_matrix(v[3:7], tol=quat_tol)
            except InvalidInput as exc:
                raise InvalidInput(f"row {row}: {exc.message}", field=f"{field}.quaternion") \
                    from exc
            H[k] = make_transform(R, v[:3] * _LEN[u])
    segs: list[Segment] = []
    start = 0
    for k in range(1, len(rows) + 1):
        if k == len(rows) or seg_keys[k] != seg_keys[k - 1] or kinds[k] != kinds[k - 1]:
            segs.append(Segment(start=start, stop=k, kind=kinds[start],  # type: ignore[arg-type]
                                name=None if seg_keys[start] in (0, "", None)
                                else str(seg_keys[start])))
            start = k
    try:
        path = ManufacturingPath(poses=H, segments=segs)
    except ValueError as exc:
        raise InvalidInput(f"invalid pose list: {exc}", field="poses") from exc
    path.report.update({"source": "pose_list", "format": fmt, "convention": conv, "units": u,
                        "n_poses": len(rows)})
    return path
