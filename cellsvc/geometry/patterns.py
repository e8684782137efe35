"""2D patterns: an ordered list of polylines (segments) in metres in the pattern plane.

Each polyline is an (N, 2) float array. Disconnected strokes are separate segments; the
projection keeps them apart and inserts retract/transition/approach moves between them.
A segment flagged ``closed`` repeats its first point at the end (so it is drawn closed);
the flag is kept so that resampling and offsetting know the curve is a loop.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellsvc.errors import InvalidInput
from cellsvc.files import check_local_file
from cellsvc.units import LENGTH_UNITS

FloatArray = NDArray[np.float64]

MAX_PATTERN_POINTS = 200_000


@dataclass
class Pattern:
    """A 2D pattern in metres. Iterates over its segments ((N, 2) arrays)."""

    segments: list[FloatArray]
    closed: list[bool] = field(default_factory=list)
    names: list[str | None] = field(default_factory=list)

    def __post_init__(self) -> None:
        segs: list[FloatArray] = []
        for i, s in enumerate(self.segments):
            a = np.asarray(s, dtype=float)
            if a.ndim != 2 or a.shape[1] != 2:
                raise InvalidInput(
                    f"pattern segment {i} must be an (N, 2) array, got shape {a.shape}",
                    field=f"pattern[{i}]",
                )
            if len(a) < 1:
                raise InvalidInput(f"pattern segment {i} is empty", field=f"pattern[{i}]")
            if not np.all(np.isfinite(a)):
                bad = int(np.nonzero(~np.all(np.isfinite(a), axis=1))[0][0])
                raise InvalidInput(
                    f"pattern segment {i} point {bad} is NaN or infinite",
                    field=f"pattern[{i}][{bad}]",
                )
            segs.append(a)
        if not segs:
            raise InvalidInput("pattern has no segments", field="pattern")
        total = sum(len(s) for s in segs)
        if total > MAX_PATTERN_POINTS:
            raise InvalidInput(
                f"pattern has {total} points; the limit is {MAX_PATTERN_POINTS}", field="pattern"
            )
        self.segments = segs
        if not self.closed:
            self.closed = [bool(len(s) > 2 and np.allclose(s[0], s[-1])) for s in segs]
        if len(self.closed) != len(segs):
            raise InvalidInput("pattern.closed must have one flag per segment", field="closed")
        if not self.names:
            self.names = [None] * len(segs)

    def __iter__(self) -> Iterator[FloatArray]:
        return iter(self.segments)

    def __len__(self) -> int:
        return len(self.segments)

    def __getitem__(self, i: int) -> FloatArray:
        return self.segments[i]

    @property
    def n_points(self) -> int:
        return sum(len(s) for s in self.segments)

    @property
    def points(self) -> FloatArray:
        """All points stacked, (sum N, 2)."""
        return np.vstack(self.segments)

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        p = self.points
        return p.min(axis=0), p.max(axis=0)

    def transformed(
        self,
        location: Sequence[float] = (0.0, 0.0),
        rotation: float = 0.0,
        scale: float = 1.0,
    ) -> Pattern:
        """Placement (3.18): p' = rho * R(theta) p + (dx, dy)."""
        if not np.isfinite(scale) or scale <= 0:
            raise InvalidInput(f"scale must be > 0, got {scale}", field="scale")
        if not np.isfinite(rotation):
            raise InvalidInput("rotation must be finite", field="rotation")
        loc = np.asarray(location, dtype=float)
        if loc.shape != (2,) or not np.all(np.isfinite(loc)):
            raise InvalidInput("location must be two finite numbers (dx, dy)", field="location")
        c, s = np.cos(rotation), np.sin(rotation)
        R = np.array([[c, -s], [s, c]])
        return Pattern(
            [scale * seg @ R.T + loc for seg in self.segments],
            closed=list(self.closed),
            names=list(self.names),
        )

    def resampled(self, step: float) -> Pattern:
        """Every segment resampled to (nearly) equal arc-length steps <= ``step``."""
        return Pattern(
            [resample_polyline(s, step) for s in self.segments],
            closed=list(self.closed),
            names=list(self.names),
        )


def as_pattern(obj: Any) -> Pattern:
    """Pattern, a single (N, 2) array or a list of them -> Pattern."""
    if isinstance(obj, Pattern):
        return obj
    if isinstance(obj, np.ndarray) and obj.ndim == 2:
        return Pattern([obj])
    if isinstance(obj, Sequence) and not isinstance(obj, (str, bytes)):
        if len(obj) == 0:
            raise InvalidInput("pattern has no segments", field="pattern")
        try:
            first = np.asarray(obj[0], dtype=float)
            if first.ndim == 1:  # a single polyline as a list of points
                return Pattern([np.asarray(obj, dtype=float)])
            segs = []
            for i, s in enumerate(obj):
                try:
                    segs.append(np.asarray(s, dtype=float))
                except (TypeError, ValueError) as exc:
                    raise InvalidInput(f"pattern segment {i} is not a list of (x, y) numbers",
                                       field=f"pattern[{i}]") from exc
            return Pattern(segs)
        except (TypeError, ValueError) as exc:
            raise InvalidInput("pattern must be (N, 2) numbers or a list of such polylines",
                               field="pattern") from exc
    raise InvalidInput(
        f"pattern must be a Pattern, an (N, 2) array or a list of them, got {type(obj).__name__}",
        field="pattern",
    )


def resample_polyline(points: FloatArray, step: float) -> FloatArray:
    """Resample a polyline (N, d) to equal arc-length spacing of at most ``step``.

    The original end points are kept; corners are cut by at most step/2 (linear interpolation
    on the original polyline, so points lie on it exactly).
    """
    if not np.isfinite(step) or step <= 0:
        raise InvalidInput(f"resolution must be > 0, got {step}", field="resolution")
    p = np.asarray(points, dtype=float)
    if len(p) < 2:
        return p.copy()
    d = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(d)])
    total = s[-1]
    if total <= 0:
        return p[:1].copy()
    n = max(int(np.ceil(total / step)), 1)
    if n + 1 > MAX_PATTERN_POINTS:
        raise InvalidInput(
            f"resolution {step} m gives {n + 1} points on a {total:.3f} m curve; the limit is "
            f"{MAX_PATTERN_POINTS}",
            field="resolution",
        )
    t = np.linspace(0.0, total, n + 1)
    # Keep the original vertices that are corners? No: equal spacing is what the planners want.
    keep = d > 0
    s_u = np.concatenate([[0.0], s[1:][keep]])
    p_u = np.vstack([p[:1], p[1:][keep]])
    return np.column_stack([np.interp(t, s_u, p_u[:, k]) for k in range(p.shape[1])])


def polyline_length(points: FloatArray) -> float:
    p = np.asarray(points, dtype=float)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


# ----------------------------------------------------------------------------- loading

DEFAULT_CHORD_TOL = 1e-4  # m: curves are sampled so no chord is farther than this from them
SVG_UNIT = 1e-3  # m per SVG user unit (after width/height/viewBox: 1 user unit = 1 mm)
_UNITS = LENGTH_UNITS  # metres per unit (cellsvc.units)


def _sample_curve(point: Any, tol: float, max_n: int = 16384) -> FloatArray:
    """Points of a curve point(t), t in [0, 1] (vectorised), chordal error <= tol."""
    n = 4
    while True:
        t = np.linspace(0.0, 1.0, n + 1)
        P = np.asarray(point(t), dtype=float).reshape(-1, 2)
        tm = 0.5 * (t[:-1] + t[1:])
        M = np.asarray(point(tm), dtype=float).reshape(-1, 2)
        a, b = P[:-1], P[1:]
        ab = b - a
        L = np.linalg.norm(ab, axis=1)
        cross = np.abs(ab[:, 0] * (M[:, 1] - a[:, 1]) - ab[:, 1] * (M[:, 0] - a[:, 0]))
        err = np.where(L > 0, cross / np.where(L > 0, L, 1), np.linalg.norm(M - a, axis=1))
        if err.max() <= tol or n >= max_n:
            return P
        n *= 2


def parametric(f: Any, t_range: tuple[float, float] = (0.0, 1.0), tol: float = DEFAULT_CHORD_TOL,
               name: str | None = None) -> Pattern:
    """Pattern from a parametric curve f(t) -> (x, y) in metres, t in ``t_range``; f may be
    vectorised (array t -> (n, 2)) or scalar. Sampled to the chordal tolerance ``tol``."""
    t0, t1 = float(t_range[0]), float(t_range[1])
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
        raise InvalidInput("t_range must be (t0, t1) with t1 > t0", field="t_range")

    def point(u: FloatArray) -> FloatArray:
        t = t0 + (t1 - t0) * np.asarray(u, dtype=float)
        try:
            out = np.asarray(f(t), dtype=float)
            if out.shape == (len(t), 2):
                return out
            if out.shape == (2, len(t)):
                return out.T
        except Exception:  # scalar-only function: fall back to a loop
            pass
        try:
            return np.array([np.asarray(f(float(x)), dtype=float).reshape(2) for x in t])
        except Exception as exc:
            raise InvalidInput(f"parametric curve failed: {exc}", field="pattern") from exc

    P = _sample_curve(point, tol)
    return Pattern([P], names=[name])


def _svg_pattern(text: str, unit: float, tol: float) -> Pattern:
    import svgelements as se

    from cellsvc.validation import check_xml

    check_xml(text, "pattern")  # entity declarations refused before svgelements sees them
    try:
        doc = se.SVG.parse(io.StringIO(text), ppi=25.4)  # 1 in = 25.4 user units -> 1 mm
    except Exception as exc:
        raise InvalidInput(f"cannot parse SVG: {type(exc).__name__}: {exc}",
                           field="pattern") from exc
    tol_u = tol / unit
    segs: list[FloatArray] = []
    closed: list[bool] = []
    names: list[str | None] = []
    for el in doc.elements():
        if not isinstance(el, se.Shape) or isinstance(el, se.Text):
            continue
        try:
            path = se.Path(el)
        except Exception:  # pragma: no cover - svgelements corner cases
            continue
        for sub in path.as_subpaths():
            pts: list[FloatArray] = []
            is_closed = False
            for s in sub:
                if isinstance(s, se.Move):
                    if s.end is not None:
                        pts.append(np.array([[s.end.x, s.end.y]]))
                    continue
                if s.start is None or s.end is None:
                    continue
                if isinstance(s, (se.Line, se.Close)):
                    pts.append(np.array([[s.end.x, s.end.y]]))
                    is_closed |= isinstance(s, se.Close)
                else:
                    P = _sample_curve(lambda t, s=s: np.asarray(s.npoint(t)), tol_u)
                    pts.append(P[1:])
            if not pts:
                continue
            P = np.vstack(pts)
            keep = np.ones(len(P), dtype=bool)  # drop repeated points
            keep[1:] = np.any(np.abs(np.diff(P, axis=0)) > 1e-12, axis=1)
            P = P[keep]
            if len(P) < 2:
                continue
            P = P * unit
            P[:, 1] = -P[:, 1]  # SVG y points down; the pattern y up (not mirrored)
            segs.append(P)
            closed.append(bool(is_closed or np.allclose(P[0], P[-1])))
            names.append(el.id if getattr(el, "id", None) else None)
    if not segs:
        raise InvalidInput("SVG contains no drawable paths/shapes", field="pattern")
    return Pattern(segs, closed=closed, names=names)


def _json_pattern(text: str, units: str | None) -> Pattern:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInput(f"invalid JSON pattern: {exc}", field="pattern") from exc
    u = units
    if isinstance(data, dict):
        u = u or data.get("units")
        raw = data.get("segments", data.get("polylines"))
        if raw is None:
            raise InvalidInput("JSON pattern needs 'segments' (list of [[x, y], ...])",
                               field="pattern.segments")
    else:
        raw = data
    u = u or "m"
    if u not in _UNITS:
        raise InvalidInput(f"units must be one of {sorted(_UNITS)}", field="units")
    if not isinstance(raw, list) or not raw:
        raise InvalidInput("JSON pattern segments must be a non-empty list",
                           field="pattern.segments")
    if isinstance(raw[0], list) and raw[0] and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw[0]):
        raw = [raw]  # a single polyline [[x, y], ...]
    segs = []
    for i, s in enumerate(raw):
        try:
            a = np.asarray(s, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"segment {i} is not a list of [x, y] numbers",
                               field=f"pattern.segments[{i}]") from exc
        if a.ndim != 2 or a.shape[1] != 2:
            raise InvalidInput(f"segment {i} must be a list of [x, y] points",
                               field=f"pattern.segments[{i}]")
        segs.append(a * _UNITS[u])
    return Pattern(segs)


def load_pattern(
    source: Any,
    *,
    units: str | None = None,
    svg_unit: float = SVG_UNIT,
    tol: float = DEFAULT_CHORD_TOL,
    center: bool | None = None,
    t_range: tuple[float, float] = (0.0, 1.0),
) -> Pattern:
    """Load a 2D pattern (metres).

    ``source``: a Pattern; an (N, 2) array or a list of them (metres); a callable f(t) ->
    (x, y) (sampled over ``t_range``); a path to an .svg or .json file; SVG or JSON text
    (str or bytes). SVG: every subpath of every path/polyline/polygon/rect/circle/ellipse/
    line is a segment, transforms and viewBox applied, curves sampled to the chordal
    tolerance ``tol`` (m, default 0.1 mm); physical units (mm, cm, in) in width/height are
    honoured and plain user units are ``svg_unit`` metres (default 1 user unit = 1 mm); y is
    flipped (SVG y down -> pattern y up). JSON: {"units": "mm", "segments": [[[x, y], ...],
    ...]} or a bare list of polylines (default units m). ``center`` (default: True for SVG,
    False otherwise) moves the bounding-box centre to the origin (the anchor).
    """
    if not np.isfinite(tol) or tol <= 0:
        raise InvalidInput("tol must be > 0 (m)", field="tol")
    kind = None
    pat: Pattern
    if isinstance(source, Pattern):
        pat = source
    elif callable(source):
        pat = parametric(source, t_range, tol)
    elif isinstance(source, (bytes, bytearray)):
        text = bytes(source).decode("utf-8", errors="replace")
        kind = "svg" if text.lstrip().startswith("<") else "json"
    elif isinstance(source, (str, os.PathLike)):
        s = str(source)
        st = s.lstrip()
        if st.startswith("<"):
            kind, text = "svg", s
        elif st.startswith(("{", "[")):
            kind, text = "json", s
        else:
            check_local_file("pattern", "a pattern file path")
            p = Path(s)
            if not p.is_file():
                raise InvalidInput(f"pattern file {s[:200]!r} does not exist", field="pattern")
            suf = p.suffix.lower()
            if suf not in (".svg", ".json"):
                raise InvalidInput(f"unsupported pattern file type {suf!r} (.svg, .json)",
                                   field="pattern")
            kind = suf[1:]
            text = p.read_text(encoding="utf-8", errors="replace")
    else:
        pat = as_pattern(source)
    if kind == "svg":
        if not np.isfinite(svg_unit) or svg_unit <= 0:
            raise InvalidInput("svg_unit must be > 0 (m per user unit)", field="svg_unit")
        if units is not None:
            svg_unit = _UNITS.get(units, 0.0) or svg_unit
        pat = _svg_pattern(text, svg_unit, tol)
    elif kind == "json":
        pat = _json_pattern(text, units)
    if center if center is not None else kind == "svg":
        lo, hi = pat.bounds()
        c = 0.5 * (lo + hi)
        pat = Pattern([s - c for s in pat.segments], closed=list(pat.closed),
                      names=list(pat.names))
    return pat
