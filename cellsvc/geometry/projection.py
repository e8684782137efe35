"""Project a 2D pattern onto a workpiece surface -> ManufacturingPath (thesis 3.2).

Placement (3.18): the pattern (metres) is scaled by ``scale``, rotated by ``rotation`` and
shifted by ``location``; its origin then goes to ``anchor`` (a surface point; the closest
surface point is used), its x axis along ``direction`` (a 3D vector projected into the
tangent plane / projection plane) and its y axis along n x direction, so the pattern reads
correctly (not mirrored) when looked at from outside the workpiece (against the outward
normal n). Defaults: anchor = the surface point closest to the top centre of the bounding
box (top along ``up``); direction = x_M of the frame there (horizontal, see frames.py).

``method="parallel"`` (3.2.2): rays along -plane_normal (default: the area-weighted mean
outward normal of the faces the pattern covers, two fixed-point iterations) through the
pattern placed in the plane through the anchor; the first hit per ray (trimesh, embree when
installed), refined to float64 on the hit triangle. Rays that miss, hit a back face or hit
at an incidence angle > ``max_incidence`` are all collected and raised as one Infeasible
with their (segment, point) indices -- never a partial path.

``method="lscm"`` (3.2.1): segmentation (segmentation.py) -> the segment under the anchor,
limited to a geodesic ball (radius 1.3 x pattern radius + 4 edges) around the anchor (a closed or
annular segment cannot be flattened without distortion, and a smaller patch distorts less);
LSCM with the two farthest vertices pinned; the uv map is rotated/scaled (similarity, local
area scale around the anchor) so the pattern is placed in metres; if pattern points fall
outside the patch, the ball grows (when it cropped the segment) or the neighbouring
segments are merged in, and the patch is flattened again (up to 8 rounds); then points
are located (cKDTree + exact barycentric test) and mapped back with barycentric
coordinates (3.19)-(3.20).

Both: resampling to equal 3D spacing ``resolution`` (two passes: the 2D parameter of each
sample is chosen so that the mapped samples are equally spaced on the surface); frames
(frames.py: z_M = -interpolated outward normal); retract/transition/approach segments
between disconnected pattern segments (transitions.py); ``path.report`` with the distortion
metrics (metrics.py) per segment.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import trimesh
from pydantic import BaseModel, ConfigDict, StrictFloat, StrictInt, ValidationError
from scipy.sparse.csgraph import connected_components, dijkstra

from cellsvc.errors import Infeasible, InvalidInput
from cellsvc.geometry import metrics
from cellsvc.geometry.frames import XRef, frames_from_normals, horizontal_x
from cellsvc.geometry.lscm import Locator, face_jacobian_svd, lscm
from cellsvc.geometry.patterns import FloatArray, Pattern, as_pattern, resample_polyline
from cellsvc.geometry.segmentation import Segmentation, boundary_edge_mask, dual_graph, segment
from cellsvc.geometry.transitions import assemble_path
from cellsvc.model.path import ManufacturingPath

DEFAULT_RESOLUTION = 0.002  # m between samples along the path
DEFAULT_APPROACH = 0.05  # m, as ProcessSpec.approach_distance
MAX_LSCM_ROUNDS = 8

# A mapper takes (n, 2) pattern-plane points and returns (face index or -1, (n, 3) points).
Mapper = Callable[[FloatArray], tuple[np.ndarray, FloatArray]]


def _unit(v: Any, field: str) -> FloatArray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-12:
        raise InvalidInput(f"{field} must be a non-zero 3-vector", field=field)
    return a / np.linalg.norm(a)


def check_mesh(mesh: Any) -> trimesh.Trimesh:
    if not isinstance(mesh, trimesh.Trimesh):
        raise InvalidInput(
            f"mesh must be a trimesh.Trimesh (see load_mesh), got {type(mesh).__name__}",
            field="mesh",
        )
    if len(mesh.faces) == 0:
        raise InvalidInput("mesh has no faces", field="mesh")
    if not np.all(np.isfinite(mesh.vertices)):
        raise InvalidInput("mesh has NaN or infinite vertices", field="mesh")
    return mesh


def surface_normals(mesh: trimesh.Trimesh, faces: np.ndarray, bary: FloatArray,
                    sharp: float = np.radians(30.0)) -> FloatArray:
    """Interpolated outward vertex normals; the face normal where the interpolated normal
    deviates from it by more than ``sharp`` (at feature edges vertex normals are averages
    across the edge, meaningless for the tool axis)."""
    vn = np.asarray(mesh.vertex_normals)[np.asarray(mesh.faces)[faces]]  # (n, 3, 3)
    n = np.einsum("nk,nkj->nj", bary, vn)
    nn = np.linalg.norm(n, axis=1)
    fn = np.asarray(mesh.face_normals)[faces]
    n = n / np.where(nn > 0, nn, 1.0)[:, None]
    bad = (nn < 1e-9) | (np.sum(n * fn, axis=1) < np.cos(sharp))
    n[bad] = fn[bad]
    return n


def _barycentric_3d(mesh: trimesh.Trimesh, faces: np.ndarray, pts: FloatArray) -> FloatArray:
    return trimesh.triangles.points_to_barycentric(mesh.triangles[faces], pts)


def default_anchor(mesh: trimesh.Trimesh, up: FloatArray) -> FloatArray:
    b = np.asarray(mesh.bounds)
    c = b.mean(axis=0)
    half = 0.5 * float(np.abs(b[1] - b[0]) @ np.abs(up))
    return c + up * (half + 1e-9)


def _closest(mesh: trimesh.Trimesh, p: FloatArray) -> tuple[FloatArray, int]:
    pts, _, tri = trimesh.proximity.closest_point(mesh, p[None, :])
    return np.asarray(pts[0]), int(tri[0])


def _resampled_map(seg2: FloatArray, mapper: Mapper, resolution: float | None
                   ) -> tuple[FloatArray, np.ndarray, FloatArray]:
    """Samples of one pattern segment equally spaced by ``resolution`` ON THE SURFACE.

    Pass 1 maps a dense 2D resampling; pass 2 chooses the 2D arc-length parameters whose
    images are equally spaced in 3D and maps them exactly. Unmappable points are kept as -1
    faces (the caller reports them)."""
    if resolution is None or len(seg2) < 2:
        f, p3 = mapper(seg2)
        return seg2, f, p3
    dense = resample_polyline(seg2, resolution / 4)
    f, p3 = mapper(dense)
    if np.any(f < 0):
        return dense, f, p3
    s2 = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    s3 = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p3, axis=0), axis=1))])
    if s3[-1] <= 0:
        return dense[:1], f[:1], p3[:1]
    n = max(1, int(np.ceil(s3[-1] / resolution - 1e-9)))
    target = np.interp(np.linspace(0, s3[-1], n + 1), s3, s2)
    q = np.column_stack([np.interp(target, s2, dense[:, k]) for k in range(2)])
    f, p3 = mapper(q)
    return q, f, p3


def _sigma_at(P2_faces: FloatArray, P3_faces: FloatArray) -> tuple[FloatArray, FloatArray]:
    return face_jacobian_svd(P2_faces, P3_faces)


# ----------------------------------------------------------------------------- parallel


class _ParallelMapper:
    def __init__(self, mesh: trimesh.Trimesh, origin: FloatArray, ex: FloatArray,
                 ey: FloatArray, n_p: FloatArray, max_incidence: float) -> None:
        self.mesh, self.O, self.ex, self.ey, self.n = mesh, origin, ex, ey, n_p
        self.cos_max = float(np.cos(max_incidence))
        self.h = float(np.linalg.norm(mesh.extents)) * 2 + float(
            np.abs((np.asarray(mesh.bounds) - origin) @ n_p).max())
        self.last_cos: FloatArray = np.zeros(0)

    def cast(self, q: FloatArray) -> tuple[np.ndarray, FloatArray, FloatArray]:
        """face (-1 miss), 3D points, cos(incidence) (signed: < 0 is a back face)."""
        n = len(q)
        o = self.O + q[:, :1] * self.ex + q[:, 1:2] * self.ey + self.h * self.n
        d = np.broadcast_to(-self.n, (n, 3)).copy()
        tri, ray = self.mesh.ray.intersects_id(o, d, multiple_hits=False)[:2]
        face = np.full(n, -1, dtype=np.int64)
        face[np.asarray(ray, dtype=np.int64)] = np.asarray(tri, dtype=np.int64)
        pts = np.full((n, 3), np.nan)
        cos = np.full(n, np.nan)
        hit = face >= 0
        if hit.any():
            fh = face[hit]
            fn = np.asarray(self.mesh.face_normals)[fh]
            v0 = np.asarray(self.mesh.vertices)[np.asarray(self.mesh.faces)[fh, 0]]
            dn = np.sum(d[hit] * fn, axis=1)
            # Exact float64 intersection with the hit triangle's plane (embree is float32).
            t = np.sum((v0 - o[hit]) * fn, axis=1) / np.where(np.abs(dn) > 1e-300, dn, 1e-300)
            pts[hit] = o[hit] + t[:, None] * d[hit]
            cos[hit] = -dn
        return face, pts, cos

    def __call__(self, q: FloatArray) -> tuple[np.ndarray, FloatArray]:
        face, pts, cos = self.cast(q)
        bad = (face < 0) | ~(cos >= self.cos_max)
        face = face.copy()
        face[bad] = -1
        return face, pts

    def plane_coords(self, P: FloatArray) -> FloatArray:
        r = P - self.O
        return np.stack([r @ self.ex, r @ self.ey], axis=-1)


def _parallel(mesh: trimesh.Trimesh, pat: Pattern, anchor: FloatArray, direction: FloatArray
              | None, plane_normal: FloatArray | None, anchor_normal: FloatArray,
              resolution: float | None, max_incidence: float, up: FloatArray,
              normals_mode: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    def basis(n_p: FloatArray) -> tuple[FloatArray, FloatArray]:
        d = direction if direction is not None else horizontal_x(-n_p[None, :], up)[0]
        ex = d - (d @ n_p) * n_p
        if np.linalg.norm(ex) < 1e-9:
            raise InvalidInput("direction is parallel to the projection direction",
                               field="direction")
        ex /= np.linalg.norm(ex)
        return ex, np.cross(n_p, ex)

    auto = plane_normal is None
    n_p = anchor_normal if auto else plane_normal
    pts_all = pat.points
    if auto:
        # Mean normal of the covered faces (thesis 3.2.2): fixed-point iteration.
        for _ in range(2):
            ex, ey = basis(n_p)
            mp = _ParallelMapper(mesh, anchor, ex, ey, n_p, np.pi / 2)
            face, _, cos = mp.cast(pts_all)
            good = (face >= 0) & (cos > 0)
            if not good.any():
                break
            w = np.asarray(mesh.area_faces)[face[good]]
            m = (np.asarray(mesh.face_normals)[face[good]] * w[:, None]).sum(axis=0)
            if np.linalg.norm(m) < 1e-12:
                break
            n_p = m / np.linalg.norm(m)
    ex, ey = basis(n_p)
    mapper = _ParallelMapper(mesh, anchor, ex, ey, n_p, max_incidence)
    out: list[dict[str, Any]] = []
    misses: list[list[int]] = []
    grazing: list[list[float]] = []
    for i, seg in enumerate(pat):
        q, face, p3 = _resampled_map(seg, mapper, resolution)
        if np.any(face < 0):
            # Re-cast the dense pattern points to classify the failures exactly.
            fq, _, cos = mapper.cast(q)
            idx_map = _nearest_pattern_index(seg, q)
            for k in np.nonzero(face < 0)[0]:
                if fq[k] < 0:
                    misses.append([i, int(idx_map[k])])
                else:
                    ang = float(np.degrees(np.arccos(np.clip(cos[k], -1, 1))))
                    grazing.append([i, int(idx_map[k]), round(ang, 3)])
            continue
        if normals_mode == "ray":
            nrm = np.broadcast_to(n_p, p3.shape).copy()
        else:
            nrm = surface_normals(mesh, face, _barycentric_3d(mesh, face, p3))
        tri3 = np.asarray(mesh.triangles)[face]
        sig = _sigma_at(mapper.plane_coords(tri3), tri3)
        out.append({"p2": q, "p3": p3, "normals": nrm, "faces": face, "sigma": sig})
    if misses or grazing:
        _raise_projection(misses, grazing, max_incidence)
    info = {"plane_normal": n_p.tolist(), "plane_x": ex.tolist(), "plane_y": ey.tolist(),
            "plane_normal_auto": auto}
    return out, info


def _nearest_pattern_index(seg: FloatArray, q: FloatArray) -> np.ndarray:
    """Index of the original pattern point nearest to each sample (for error reports)."""
    from scipy.spatial import cKDTree

    return np.asarray(cKDTree(seg).query(q)[1])


def _raise_projection(misses: list, grazing: list, max_incidence: float) -> None:
    # Collapse runs: report unique (segment, pattern index) pairs, capped for readability.
    um = sorted({(a, b) for a, b in misses})
    ug = sorted({(a, b, c) for a, b, c in grazing}, key=lambda x: (x[0], x[1]))
    seen: set[tuple[int, int]] = set()
    ug2 = []
    for a, b, c in ug:
        if (a, b) not in seen:
            seen.add((a, b))
            ug2.append([a, b, c])
    msg = (f"parallel projection failed: {len(um)} pattern point(s) miss the mesh, "
           f"{len(ug2)} hit it at more than {np.degrees(max_incidence):.1f} deg incidence "
           "(or a back face)")
    raise Infeasible(msg, details={
        "constraint": "parallel_projection",
        "misses": [list(x) for x in um[:1000]],
        "grazing": ug2[:1000],
        "value": {"n_misses": len(um), "n_grazing": len(ug2)},
        "max_incidence_deg": float(np.degrees(max_incidence)),
        "hint": "use method='lscm', a smaller pattern, or another plane_normal",
    })


# ----------------------------------------------------------------------------- LSCM


class _LscmMapper:
    def __init__(self, mesh: trimesh.Trimesh, faces: np.ndarray, uv: FloatArray,
                 vids: np.ndarray) -> None:
        self.mesh, self.faces = mesh, faces  # faces: indices into mesh.faces
        self.vids = vids  # local vertex -> mesh vertex
        self.uvf = uv  # (n_local_vertices, 2) placed uv (pattern coordinates)
        Fl = np.searchsorted(vids, np.asarray(mesh.faces)[faces])
        self.Fl = Fl
        self.loc = Locator(uv, Fl)

    def locate(self, q: FloatArray) -> tuple[np.ndarray, FloatArray]:
        lf, bary = self.loc.locate(q)
        return lf, bary

    def __call__(self, q: FloatArray) -> tuple[np.ndarray, FloatArray]:
        lf, bary = self.locate(q)
        ok = lf >= 0
        face = np.full(len(q), -1, dtype=np.int64)
        face[ok] = self.faces[lf[ok]]
        pts = np.full((len(q), 3), np.nan)
        if ok.any():
            tri = np.asarray(self.mesh.triangles)[face[ok]]
            pts[ok] = np.einsum("nk,nkj->nj", bary[ok], tri)  # (3.19)
        return face, pts


def _flatten_region(mesh: trimesh.Trimesh, faces: np.ndarray, f0: int, anchor: FloatArray,
                    d3: FloatArray, r_p: float, ball_dist: FloatArray, solver: str
                    ) -> tuple[_LscmMapper, dict[str, Any]]:
    # Zero-area triangles (unrepaired meshes) cannot be flattened nor hold points: skip.
    area = np.asarray(mesh.area_faces)[faces]
    keep = area > 1e-20 * max(float(np.max(mesh.extents)) ** 2, 1e-300)
    keep[faces == f0] = True
    faces = faces[keep]
    F = np.asarray(mesh.faces)[faces]
    vids, Fl = np.unique(F, return_inverse=True)
    Fl = Fl.reshape(-1, 3)
    V = np.asarray(mesh.vertices)[vids]
    # A closed patch (no boundary edge) cannot be flattened.
    e = np.sort(np.vstack([Fl[:, [0, 1]], Fl[:, [1, 2]], Fl[:, [2, 0]]]), axis=1)
    if not np.any(boundary_edge_mask(e)):
        raise Infeasible("the region to flatten is closed (the pattern wraps around the "
                         "workpiece); use a smaller pattern",
                         details={"constraint": "lscm_region", "value": len(faces)})
    uv = lscm(V, Fl, solver=solver)
    A2 = 0.5 * ((uv[Fl[:, 1], 0] - uv[Fl[:, 0], 0]) * (uv[Fl[:, 2], 1] - uv[Fl[:, 0], 1])
                - (uv[Fl[:, 1], 1] - uv[Fl[:, 0], 1]) * (uv[Fl[:, 2], 0] - uv[Fl[:, 0], 0]))
    if A2.sum() < 0:  # keep the orientation of the outward normal (pattern not mirrored)
        uv[:, 1] = -uv[:, 1]
        A2 = -A2
    A3 = np.asarray(mesh.area_faces)[faces]
    near = ball_dist[faces] <= max(r_p, 1e-12)
    if near.sum() < 3:
        near = np.ones(len(faces), dtype=bool)
    scale = float(np.sqrt(A3[near].sum() / max(A2[near].sum(), 1e-300)))
    # Anchor and direction in uv: barycentric in f0, direction through f0's Jacobian.
    k0 = int(np.nonzero(faces == f0)[0][0])
    tri3 = V[Fl[k0]]
    b0 = trimesh.triangles.points_to_barycentric(tri3[None], anchor[None])[0]
    tri2 = uv[Fl[k0]]
    a_uv = b0 @ tri2
    D2 = np.column_stack([tri2[1] - tri2[0], tri2[2] - tri2[0]])
    D3 = np.column_stack([tri3[1] - tri3[0], tri3[2] - tri3[0]])
    J = D3 @ np.linalg.inv(D2)  # uv -> 3D
    d_uv = np.linalg.lstsq(J, d3, rcond=None)[0]
    ang = float(np.arctan2(d_uv[1], d_uv[0]))
    c, s = np.cos(-ang), np.sin(-ang)
    R = np.array([[c, -s], [s, c]])
    placed = scale * (uv - a_uv) @ R.T
    mapper = _LscmMapper(mesh, faces, placed, vids)
    # LSCM is not guaranteed injective: flipped triangles mean the patch folds over in uv
    # and points there may map to the wrong place (reported as a warning).
    flipped = int(np.sum(A2 < 0))
    info = {"n_faces_flattened": len(faces), "uv_scale": scale, "lscm_flipped_faces": flipped}
    return mapper, info


def _lscm_project(mesh: trimesh.Trimesh, pat: Pattern, anchor: FloatArray, f0: int,
                  d3: FloatArray, resolution: float | None, seg: Segmentation, solver: str,
                  sharp: float) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    G = dual_graph(mesh)
    c = np.asarray(mesh.triangles_center)
    r_p = float(np.linalg.norm(pat.points, axis=1).max())
    h = float(np.asarray(mesh.edges_unique_length).mean())
    R = 1.3 * r_p + 4.0 * h  # dual-graph distances overestimate geodesics a little
    d0 = float(np.linalg.norm(c[f0] - anchor))
    all_dist = dijkstra(G, indices=f0) + d0
    max_dist = float(all_dist[np.isfinite(all_dist)].max())
    labels = seg.labels
    region = {int(labels[f0])}
    n_f = len(mesh.faces)
    info: dict[str, Any] = {}
    last_outside: list[list[int]] = []
    for rnd in range(MAX_LSCM_ROUNDS):
        sel = (all_dist <= R) & np.isin(labels, list(region))
        sel[f0] = True
        # Keep the connected piece containing the anchor face.
        idx = np.nonzero(sel)[0]
        sub = G[idx][:, idx]
        _, comp = connected_components(sub, directed=False)
        faces = idx[comp == comp[int(np.nonzero(idx == f0)[0][0])]]
        mapper, info = _flatten_region(mesh, faces, f0, anchor, d3, r_p, all_dist, solver)
        outside: list[list[int]] = []
        results: list[dict[str, Any]] = []
        for i, s in enumerate(pat):
            q, face, p3 = _resampled_map(s, mapper, resolution)
            if np.any(face < 0):
                near_idx = _nearest_pattern_index(s, q)
                outside += [[i, int(near_idx[k])] for k in np.nonzero(face < 0)[0]]
                continue
            nrm = surface_normals(mesh, face, _barycentric_3d(mesh, face, p3), sharp)
            lf = np.searchsorted(mapper.faces, face)  # sorted (np.nonzero order)
            P2 = mapper.uvf[mapper.Fl[lf]]
            P3 = np.asarray(mesh.triangles)[face]
            results.append({"p2": q, "p3": p3, "normals": nrm, "faces": face,
                            "sigma": _sigma_at(P2, P3)})
        if not outside:
            info.update({"rounds": rnd + 1, "segments_merged": sorted(region),
                         "n_segments_total": seg.n_segments, "ball_radius": R})
            return results, info
        last_outside = outside
        # Grow: neighbouring segments of the current patch and a larger ball.
        in_patch = np.zeros(n_f, dtype=bool)
        in_patch[faces] = True
        adj = np.asarray(mesh.face_adjacency)
        cross = in_patch[adj[:, 0]] ^ in_patch[adj[:, 1]]
        nb = adj[cross].ravel()
        nb = nb[~in_patch[nb]]
        cropped = bool(np.any(np.isin(labels, list(region)) & ~in_patch))
        if cropped and R < max_dist:
            # The ball, not the segment border, limited the patch: grow the ball first.
            R = min(R * 1.5, max_dist * 1.01)
            continue
        new_region = region | {int(x) for x in np.unique(labels[nb])}
        if new_region == region:
            break
        region = new_region
    um = sorted({(a, b) for a, b in last_outside})
    raise Infeasible(
        f"LSCM projection failed: {len(um)} pattern point(s) fall outside the flattenable "
        "region around the anchor",
        details={"constraint": "lscm_projection", "outside": [list(x) for x in um[:1000]],
                 "value": {"n_outside": len(um)}, "segments_merged": sorted(region)},
    )


# ----------------------------------------------------------------------------- API


class ProjectionOptions(BaseModel):
    """The options of :func:`project` (see its docstring), validated once."""

    model_config = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)
    method: str = "lscm"
    anchor: Any = None  # 3D point (m); default: the mesh's top centre
    direction: Any = None  # pattern x on the surface
    location: Any = None  # pattern offset (m) before placing it
    rotation: float = 0.0
    scale: float = 1.0
    plane_normal: Any = None  # parallel projection: the plane's normal
    resolution: StrictFloat | StrictInt | None = DEFAULT_RESOLUTION
    approach_distance: float | None = None
    reference_x: Any = None  # XRef: "auto" | "horizontal" | "tangent" | 3-vector
    up: Any = (0.0, 0.0, 1.0)
    max_incidence: float = float(np.radians(75.0))
    normals: str = "surface"
    segmentation: Any = None  # a Segmentation to reuse
    sharpness_threshold: float = float(np.radians(30.0))
    solver: str = "igl"
    lead_in_out: bool = False
    # {metric: (min, max)} over the per-segment distortion metrics (issue 13); None: the
    # default DEFAULT_DISTORTION_LIMITS (length ratio in [0.8, 1.25]); {}: no limit
    distortion_limits: dict[str, tuple[float, float]] | None = None


def project(mesh: trimesh.Trimesh, pattern: Pattern | Sequence[Any] | np.ndarray,
            options: ProjectionOptions | None = None, **kw: Any) -> ManufacturingPath:
    """Project ``pattern`` onto ``mesh``; see the module docstring for the method.

    ``options`` (:class:`ProjectionOptions`) or its fields as keywords. Units are
    metres/radians. ``resolution`` is the spacing of the samples on the surface
    (None: the pattern's own points, mapped as they are). ``approach_distance`` (default
    0.05 m) is the retract/approach height between disconnected segments. ``reference_x``:
    "auto" (default), "horizontal", "tangent" or a 3-vector (frames.py). ``normals``
    (parallel only): "surface" (z_M = -interpolated normal, default) or "ray" (z_M = ray
    direction, as in the thesis; all frames equal). Returns a ManufacturingPath whose
    ``report`` holds the placement, per-segment distortion metrics and a summary.
    ``distortion_limits``: {metric: (lo, hi)} over the per-segment metrics (default
    ``DEFAULT_DISTORTION_LIMITS``: length ratio surface/pattern in [0.8, 1.25]); a segment
    outside raises Infeasible naming the metric, the value and the bound. ``{}``: no limit.
    """
    if options is None:
        try:
            options = ProjectionOptions(**kw)
        except ValidationError as exc:
            err = exc.errors()[0]
            name = str(err["loc"][0]) if err.get("loc") else "options"
            raise InvalidInput(f"{name}: {err['msg']}", field=name) from None
    elif kw:
        raise InvalidInput("give the projection options either as a model or as keywords",
                           field="options")
    o = options
    method, anchor, direction, location = o.method, o.anchor, o.direction, o.location
    rotation, scale, plane_normal, resolution = o.rotation, o.scale, o.plane_normal, o.resolution
    approach_distance, reference_x, up = o.approach_distance, o.reference_x, o.up
    max_incidence, normals, segmentation = o.max_incidence, o.normals, o.segmentation
    sharpness_threshold, solver, lead_in_out = o.sharpness_threshold, o.solver, o.lead_in_out
    distortion_limits = o.distortion_limits
    mesh = check_mesh(mesh)
    if method not in ("lscm", "parallel"):
        raise InvalidInput(f"method must be 'lscm' or 'parallel', got {method!r}",
                           field="method")
    if normals not in ("surface", "ray"):
        raise InvalidInput("normals must be 'surface' or 'ray'", field="normals")
    if resolution is not None and (not np.isfinite(resolution) or resolution <= 0):
        raise InvalidInput(f"resolution must be > 0 m, got {resolution}", field="resolution")
    if not 0 < max_incidence < np.pi / 2:
        raise InvalidInput("max_incidence must be in (0, pi/2) rad", field="max_incidence")
    upv = _unit(up, "up")
    pat = as_pattern(pattern).transformed(location if location is not None else (0.0, 0.0),
                                          rotation, scale)
    x_ref: XRef = "auto" if reference_x is None else reference_x
    a_req = default_anchor(mesh, upv) if anchor is None else np.asarray(anchor, dtype=float)
    if a_req.shape != (3,) or not np.all(np.isfinite(a_req)):
        raise InvalidInput("anchor must be a 3D point (m)", field="anchor")
    a_pt, f0 = _closest(mesh, a_req)
    a_n = surface_normals(mesh, np.array([f0]),
                          _barycentric_3d(mesh, np.array([f0]), a_pt[None]))[0]
    if direction is not None:
        d = _unit(direction, "direction")
    else:
        d = None
    report: dict[str, Any] = {
        "method": method,
        "anchor": a_pt.tolist(),
        "anchor_requested": a_req.tolist(),
        "anchor_distance": float(np.linalg.norm(a_pt - a_req)),
        "rotation": float(rotation), "scale": float(scale),
        "location": list(map(float, location)) if location is not None else [0.0, 0.0],
        "resolution": resolution,
    }
    if method == "parallel":
        pn = None if plane_normal is None else _unit(plane_normal, "plane_normal")
        results, info = _parallel(mesh, pat, a_pt, d, pn, a_n, resolution, max_incidence,
                                  upv, normals)
    else:
        if d is None:
            d3 = horizontal_x(-a_n[None, :], upv)[0]
        else:
            d3 = d - (d @ a_n) * a_n
            if np.linalg.norm(d3) < 1e-9:
                raise InvalidInput("direction is parallel to the surface normal at the anchor",
                                   field="direction")
            d3 /= np.linalg.norm(d3)
        seg = segmentation if segmentation is not None else segment(
            mesh, threshold=sharpness_threshold)
        results, info = _lscm_project(mesh, pat, a_pt, f0, d3, resolution, seg, solver,
                                      sharpness_threshold)
        info["direction"] = d3.tolist()
    report.update(info)
    seg_metrics = []
    seg_poses = []
    for r in results:
        seg_metrics.append(metrics.segment_metrics(r["p2"], r["p3"], r["normals"], r["sigma"]))
        seg_poses.append(frames_from_normals(r["p3"], r["normals"], x_ref, upv))
    report["segments"] = seg_metrics
    report["summary"] = metrics.summary(seg_metrics)
    _check_distortion(seg_metrics, DEFAULT_DISTORTION_LIMITS if distortion_limits is None
                      else distortion_limits, report)
    report["failures"] = []
    warnings: list[str] = []
    if report.get("lscm_flipped_faces"):
        warnings.append(f"{report['lscm_flipped_faces']} triangles flip in the LSCM "
                        "flattening (the patch folds over); check stretch_max")
    report["warnings"] = warnings
    ad = DEFAULT_APPROACH if approach_distance is None else float(approach_distance)
    return assemble_path(seg_poses, approach_distance=ad, names=pat.names,
                         resolution=resolution, lead_in_out=lead_in_out, report=report,
                         collides=_collider(mesh, 0.5 * ad) if ad > 0 else None)


DEFAULT_DISTORTION_LIMITS: dict[str, tuple[float, float]] = {"length_ratio": (0.8, 1.25)}


def _check_distortion(seg_metrics: list[dict[str, Any]],
                      limits: dict[str, tuple[float, float]], report: dict[str, Any]) -> None:
    """Refuse a pattern distorted beyond ``limits`` (an oversized LSCM pattern becomes a
    path many times longer than drawn, with only a few flipped triangles to tell)."""
    for name, bound in limits.items():
        try:
            lo, hi = (float(bound[0]), float(bound[1]))
        except (TypeError, ValueError, IndexError):
            raise InvalidInput(f"distortion_limits[{name!r}] must be (min, max)",
                               field=f"distortion_limits.{name}") from None
        if not lo <= hi:
            raise InvalidInput(f"distortion_limits[{name!r}] needs min <= max",
                               field=f"distortion_limits.{name}")
        for i, m in enumerate(seg_metrics):
            if name not in m:
                raise InvalidInput(f"unknown distortion metric {name!r}; known: "
                                   f"{sorted(k for k, v in m.items() if isinstance(v, float))}",
                                   field=f"distortion_limits.{name}")
            v = float(m[name])
            if not lo <= v <= hi:
                raise Infeasible(
                    f"pattern segment {i}: {name} = {v:.4g} is outside [{lo:g}, {hi:g}] "
                    "(the pattern is distorted too much on this surface; make it smaller, "
                    "move the anchor or raise distortion_limits)",
                    details={"metric": name, "value": v, "bound": [lo, hi], "segment": i,
                             "constraint": f"distortion.{name}",
                             "summary": report.get("summary")})


def _collider(mesh: trimesh.Trimesh, clearance: float) -> Callable[[FloatArray], np.ndarray]:
    """Transition points inside the workpiece or closer than ``clearance`` to it."""
    def collides(P: FloatArray) -> np.ndarray:
        _, dist, _ = trimesh.proximity.closest_point(mesh, P)
        bad = np.asarray(dist) < clearance
        if mesh.is_watertight:
            bad |= np.asarray(mesh.ray.contains_points(P), dtype=bool)
        return bad

    return collides
