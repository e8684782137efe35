"""Descartes-style ladder-graph planner: sampled tolerances / redundant DoF, one DP pass.

Per path pose k the process tolerances of its segment are sampled (``free`` rotation every
``rot_step``, windows on a grid, exact axes at 0), giving target poses H_P_M,k H_M_T(s). IK of
every sample gives the rung nodes (pose k, sample s, solution j); nodes outside the joint limits
(or colliding, when collision checking is on) are pruned before the search. Edges are only
evaluated between the surviving nodes of consecutive rungs, lazily inside the DP loop: weight
||dq||_2 (if < q_dist) plus the node's tolerance penalty sum_a w_a * dev_a^2.

Implementation (sized for 1000+ poses x 1000+ nodes per rung):
- one ``robot.ik_batch`` call per chunk of (pose, sample) targets; nodes live in flat arrays
  (joint values, pose index, sample index), no Python object per node;
- edges of a rung pair come from a KD-tree radius query (``cKDTree.sparse_distance_matrix``,
  the q_dist ball), so a rung pair costs O(edges), not O(n_k n_{k+1}); the min-plus step of the
  DP is one lexsort over those edges;
- collision pruning (cells with obstacles only) first computes vectorised lower bounds of the
  node-obstacle distances (batched FK, capsule-vs-box by golden-section on the convex segment
  distance, bounding spheres otherwise); only nodes the bound cannot clear go to the exact
  python-fcl/coal checker.
- redundant robots (iiwa): the arm angle is sampled on a coarser grid (``psi_step``, default
  ``REDUNDANT_PSI_STEP``), rotation windows on ``rot_window_step`` and only the
  ``max_window_axes`` lowest-weight windows; the (3.64) filter (``filter_dist``) is optional.

It is the product's tolerance-aware planner without NLP and the baseline of the optimal
planner. ``PlanResult.deviations`` holds the deviation (x, y, z, rx, ry, rz) used per pose.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np

from cellsvc.errors import InvalidInput
from cellsvc.model.process import AXES, ProcessSpec
from cellsvc.transforms import rpy_to_matrix

# Redundant robots only (robot.redundancy > 0), used where the option is None. The arm-angle
# grid multiplies every rung, so the ladder samples it on 30 deg (the fast planner: 5 deg);
# rotation windows on 15 deg (adjacent samples must stay within q_dist to be connected: 20 deg
# tilt steps of the iiwa are ~0.57 rad apart), and only the two window axes of lowest weight
# are sampled (the others held at nominal): 7 x 7 tilt samples x 12 arm angles x the branches
# keep a rung near 2000 nodes (Tab. 5.1: rx, ry sampled, the rz spin window (weight 30) not).
REDUNDANT_PSI_STEP = np.deg2rad(30.0)
REDUNDANT_ROT_WINDOW_STEP = np.deg2rad(15.0)
REDUNDANT_MAX_WINDOW_AXES = 2

GRAPH_DEFAULTS: dict[str, Any] = {
    "q_dist": 0.5,  # rad, max ||dq||_2 of an edge
    "rot_step": np.deg2rad(10.0),  # sampling of free rotations (and windows, see below)
    "rot_window_step": None,  # sampling of rotation windows (None: rot_step; redundant 15 deg)
    "trans_samples": 5,  # samples of a translation window
    "rot_window_samples": None,  # samples of a rotation window (None: from rot_window_step)
    # Sample only the k lowest-weight window axes, hold the others at nominal (None: all for
    # non-redundant robots, REDUNDANT_MAX_WINDOW_AXES for redundant ones; 6 = all always).
    "max_window_axes": None,
    "max_samples": 400,  # cap on samples per pose (product over axes)
    "motion_weight": 1.0,
    "tolerance_weight": 1.0,  # scales the AxisTolerance.weight penalties
    "psi_step": None,  # arm-angle grid of redundant robots (None: REDUNDANT_PSI_STEP)
    "filter_dist": None,  # (3.64) filter of each sample's IK set (rad, max norm; None/0: off)
    "q_min": None,
    "q_max": None,
    "collision": None,
    "max_nodes_per_pose": 4000,  # memory guard: nodes of one rung within the joint limits
    # Deviation *rate* between adjacent poses (issue 13): a tolerance step between poses
    # 1 mm apart swings the TCP off the path along the joint motion between them. Edges pay
    # deviation_rate_weight * |d dev|^2 / ds (rad^2 / m; translations scaled by 0.1 m), and
    # edges faster than max_deviation_rate (rad per m of path; None: no cap) are dropped.
    "deviation_rate_weight": 1e-2,
    "max_deviation_rate": None,
}

_TARGET_CHUNK = 16384  # IK targets per ik_batch call (bounds the transient solution lists)
_LB_CHUNK = 8192  # nodes per vectorised collision lower-bound block


def axis_samples(tol: Any, rot: bool, opts: dict[str, Any]) -> np.ndarray:
    if tol.mode == "exact":
        return np.zeros(1)
    if tol.mode == "free":
        if not rot:
            # A free translation has no natural range; sample +-10 mm.
            return np.linspace(-0.01, 0.01, int(opts["trans_samples"]))
        step = float(opts["rot_step"])
        return np.arange(-np.pi, np.pi - 1e-9, step)
    if rot:
        wstep = float(opts.get("rot_window_step") or opts["rot_step"])
        n = opts["rot_window_samples"] or max(2, int(np.ceil((tol.max - tol.min) / wstep
                                                             - 1e-9)) + 1)
    else:
        n = int(opts["trans_samples"])
    vals = np.linspace(tol.min, tol.max, int(n))
    # Always include the nominal pose so "graph" is never worse than following exactly.
    return np.unique(np.concatenate([vals, [0.0]]))


def sample_deviations(tols: dict[str, Any], opts: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(S, 6) deviation samples and (S,) tolerance penalty, nominal (all zero) first."""
    per_axis = [axis_samples(tols[a], a.startswith("r"), opts) for a in AXES]
    kmax = opts.get("max_window_axes")
    if kmax is not None:
        windows = [a for a in AXES if tols[a].mode == "window"]
        keep = sorted(windows, key=lambda a: (tols[a].weight, AXES.index(a)))[:int(kmax)]
        per_axis = [np.zeros(1) if a in windows and a not in keep else v
                    for a, v in zip(AXES, per_axis, strict=True)]
    S = int(np.prod([len(v) for v in per_axis]))
    if S > opts["max_samples"]:
        raise InvalidInput(f"{S} deviation samples per pose exceed max_samples="
                           f"{opts['max_samples']}; coarsen rot_step / rot_window_step / "
                           "trans_samples", field="max_samples")
    dev = np.array(list(itertools.product(*per_axis)), dtype=float).reshape(-1, 6)
    w = np.array([tols[a].weight if tols[a].mode == "window" else 0.0 for a in AXES])
    pen = (dev**2 * w).sum(axis=1) * opts["tolerance_weight"]
    order = np.lexsort((np.abs(dev).sum(axis=1),))  # nominal first, deterministic
    return dev[order], pen[order]


def deviation_transforms(dev: np.ndarray) -> np.ndarray:
    """H_M_T for each deviation row (x, y, z, rx, ry, rz), R = Rz Ry Rx (2.2)."""
    H = np.tile(np.eye(4), (len(dev), 1, 1))
    for i, d in enumerate(dev):
        H[i, :3, :3] = rpy_to_matrix(d[3:])
        H[i, :3, 3] = d[:3]
    return H


def _options(options: dict[str, Any], redundant: bool) -> dict[str, Any]:
    unknown = set(options) - set(GRAPH_DEFAULTS)
    if unknown:
        raise InvalidInput(f"unknown graph-planner options {sorted(unknown)}; known: "
                           f"{sorted(GRAPH_DEFAULTS)}", field=sorted(unknown)[0])
    opts = {**GRAPH_DEFAULTS, **options}
    if not (isinstance(opts["q_dist"], (int, float)) and np.isfinite(opts["q_dist"])
            and opts["q_dist"] > 0):
        raise InvalidInput("q_dist must be a positive number (rad)", field="q_dist")
    for name in ("rot_step", "rot_window_step", "psi_step"):
        v = opts[name]
        if v is not None and not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
            raise InvalidInput(f"{name} must be a positive angle (rad)", field=name)
    fd = opts["filter_dist"]
    if fd is not None and not (isinstance(fd, (int, float)) and np.isfinite(fd) and fd >= 0):
        raise InvalidInput("filter_dist must be >= 0 (rad)", field="filter_dist")
    kw = opts["max_window_axes"]
    if kw is not None and not (isinstance(kw, (int, np.integer)) and kw >= 0):
        raise InvalidInput("max_window_axes must be a non-negative integer or None",
                           field="max_window_axes")
    for name in ("deviation_rate_weight", "max_deviation_rate"):
        v = opts[name]
        if v is not None and not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
            raise InvalidInput(f"{name} must be a number >= 0", field=name)
    mn = opts["max_nodes_per_pose"]
    if not (isinstance(mn, (int, np.integer)) and mn > 0):
        raise InvalidInput("max_nodes_per_pose must be a positive integer",
                           field="max_nodes_per_pose")
    if redundant:
        if opts["psi_step"] is None:
            opts["psi_step"] = REDUNDANT_PSI_STEP
        if opts["rot_window_step"] is None:
            opts["rot_window_step"] = REDUNDANT_ROT_WINDOW_STEP
        if opts["max_window_axes"] is None:
            opts["max_window_axes"] = REDUNDANT_MAX_WINDOW_AXES
    else:
        opts["psi_step"] = None
    return opts


# --------------------------------------------------------------------------- ladder nodes
def _ladder_nodes(ck: Any, path: Any, process: ProcessSpec, opts: dict[str, Any],
                  lo: np.ndarray, hi: np.ndarray) -> dict[str, Any]:
    """Flat node arrays of all rungs, within the joint limits, sorted by pose.

    Returns q (M, dof), pose (M,), sample (M,) (global sample id), pen (M,), the global
    deviation table dev_all (S_tot, 6), samples per segment and the raw node count.
    """
    robot = ck.robot
    dof = robot.dof
    poses = np.asarray(path.poses, dtype=float)
    N = len(poses)
    seg_of = np.zeros(N, dtype=int)
    for i, s in enumerate(path.segments):
        seg_of[s.start:s.stop] = i
    fd = opts["filter_dist"] or None
    qs: list[np.ndarray] = []
    pose_l: list[np.ndarray] = []
    samp_l: list[np.ndarray] = []
    devs: list[np.ndarray] = []
    pens: list[np.ndarray] = []
    n_samples: dict[int, int] = {}
    n_raw = 0
    s_off = 0
    per_pose = np.zeros(N, dtype=np.int64)
    mx = int(opts["max_nodes_per_pose"])
    for seg in range(len(path.segments)):
        ks = np.nonzero(seg_of == seg)[0]
        dev, pen = sample_deviations(process.for_segment(seg), opts)
        S = len(dev)
        n_samples[seg] = S
        Hd = deviation_transforms(dev)
        chunk_poses = max(1, _TARGET_CHUNK // S)
        for c0 in range(0, len(ks), chunk_poses):
            kc = ks[c0:c0 + chunk_poses]
            targets = (poses[kc][:, None] @ Hd[None]).reshape(-1, 4, 4)
            sols = robot.ik_batch(ck.flange_targets(targets), psi_step=opts["psi_step"],
                                  q_dist=fd)
            lens = np.fromiter((len(x) for x in sols), dtype=np.int64, count=len(sols))
            n_raw += int(lens.sum())
            if not lens.sum():
                continue
            flat = np.concatenate([np.asarray(x, dtype=float).reshape(-1, dof)
                                   for x in sols if len(x)])
            tid = np.repeat(np.arange(len(sols)), lens)
            ok = np.all((flat >= lo - 1e-9) & (flat <= hi + 1e-9), axis=1)
            flat, tid = flat[ok], tid[ok]
            pk = kc[tid // S]
            cnt = np.bincount(pk, minlength=N)
            per_pose += cnt
            if per_pose.max() > mx:
                k = int(per_pose.argmax())
                raise InvalidInput(f"pose {k} has {int(per_pose[k])} ladder nodes within the "
                                   f"joint limits (> max_nodes_per_pose={mx}); coarsen "
                                   "rot_step / rot_window_step / trans_samples, psi_step or "
                                   "raise filter_dist", field="max_nodes_per_pose")
            qs.append(flat)
            pose_l.append(pk)
            samp_l.append(s_off + tid % S)
        devs.append(dev)
        pens.append(pen)
        s_off += S
    dev_all = np.concatenate(devs) if devs else np.zeros((0, 6))
    pen_all = np.concatenate(pens) if pens else np.zeros(0)
    if qs:
        q = np.concatenate(qs)
        pose = np.concatenate(pose_l)
        samp = np.concatenate(samp_l)
        order = np.argsort(pose, kind="stable")  # pose-major; stable keeps sample order
        q, pose, samp = q[order], pose[order], samp[order]
    else:
        q = np.zeros((0, dof))
        pose = np.zeros(0, dtype=np.int64)
        samp = np.zeros(0, dtype=np.int64)
    return {"q": q, "pose": pose, "sample": samp, "pen": pen_all[samp], "dev_all": dev_all,
            "n_samples": n_samples, "n_raw": n_raw}


# --------------------------------------------------------------------------- collision
def _axis_rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations about the unit ``axis`` (Rodrigues), vectorised."""
    a = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    s = np.sin(angles)[:, None, None]
    c = np.cos(angles)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


_REVOLUTE = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2,
             "JointModelRevoluteUnaligned": -1}
_PRISMATIC = {"JointModelPX": 0, "JointModelPY": 1, "JointModelPZ": 2,
              "JointModelPrismaticUnaligned": -1}


def _fk_stack(model: Any, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Joint-major oMi: rotations (njoints, n, 3, 3), translations (njoints, n, 3); the
    constant placements are applied as one (3n x 3) GEMM each."""
    n = len(Q)
    nj = int(model.njoints)
    R = np.empty((nj, n, 3, 3))
    t = np.empty((nj, n, 3))
    R[0] = np.eye(3)
    t[0] = 0.0
    for j in range(1, nj):
        jm = model.joints[j]
        name = jm.shortname()
        qi = Q[:, int(jm.idx_q)]
        pl = model.jointPlacements[j]
        MR = np.asarray(pl.rotation)
        Mt = np.asarray(pl.translation)
        p = int(model.parents[j])
        Rp2 = R[p].reshape(-1, 3)
        t[j] = t[p] + (Rp2 @ Mt).reshape(n, 3)
        RpM = (Rp2 @ MR).reshape(n, 3, 3)
        if name in _REVOLUTE:
            ax = _REVOLUTE[name]
            if ax < 0:
                R[j] = RpM @ _axis_rotations(np.asarray(jm.extract().axis, dtype=float), qi)
                continue
            # A rotation about a coordinate axis mixes two columns of RpM only.
            c, s = np.cos(qi)[:, None], np.sin(qi)[:, None]
            i1, i2 = [(1, 2), (2, 0), (0, 1)][ax]
            Rj = R[j]
            Rj[:, :, ax] = RpM[:, :, ax]
            Rj[:, :, i1] = c * RpM[:, :, i1] + s * RpM[:, :, i2]
            Rj[:, :, i2] = c * RpM[:, :, i2] - s * RpM[:, :, i1]
        elif name in _PRISMATIC:
            ax = _PRISMATIC[name]
            axis = (np.asarray(jm.extract().axis, dtype=float) if ax < 0 else np.eye(3)[ax])
            R[j] = RpM
            t[j] += (RpM.reshape(-1, 3) @ axis).reshape(n, 3) * qi[:, None]
        else:
            return None
    return R, t


def joint_placements_batch(model: Any, Q: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray] | None:
    """oMi of a pinocchio model for every row of Q, vectorised over rows: rotations
    (n, njoints, 3, 3) and translations (n, njoints, 3), index 0 = identity. None for joint
    types other than revolute / prismatic (the caller falls back to the exact checker)."""
    out = _fk_stack(model, np.asarray(Q, dtype=float))
    if out is None:
        return None
    return out[0].swapaxes(0, 1), out[1].swapaxes(0, 1)


def _segment_box_distance(P0: np.ndarray, P1: np.ndarray, R: np.ndarray, t: np.ndarray,
                          h: np.ndarray, iters: int = 28) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bound of the distance of segments P0-P1 (n, 3) to one oriented box
    (rotation R box->B, centre t, half sides h): the point-box distance is convex along the
    segment, so
    golden-section search finds its minimum; the best value found is an upper bound, minus the
    Lipschitz bound L * bracket a lower bound (gap < 1e-6 m for 1 m segments). Inside the box
    the point distance is 0, so the upper bound of a capsule is -radius there: it penetrates
    by at least its radius."""
    a0 = (P0 - t) @ R  # box coordinates
    d = (P1 - P0) @ R
    L = np.linalg.norm(d, axis=1)

    def f(s: np.ndarray) -> np.ndarray:
        u = a0 + s[:, None] * d
        return np.linalg.norm(np.maximum(np.abs(u) - h, 0.0), axis=1)

    g = (np.sqrt(5.0) - 1.0) / 2.0
    n = len(P0)
    lo = np.zeros(n)
    hi = np.ones(n)
    x1 = hi - g * (hi - lo)
    x2 = lo + g * (hi - lo)
    f1, f2 = f(x1), f(x2)
    for _ in range(iters):
        # Convex f and f1 <= f2: a minimiser lies in [lo, x2] (else in [x1, hi]).
        left = f1 <= f2
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        x1n = np.where(left, hi - g * (hi - lo), x2)
        x2n = np.where(left, x1, lo + g * (hi - lo))
        fe = f(np.where(left, x1n, x2n))  # one new evaluation per row
        f1, f2 = np.where(left, fe, f2), np.where(left, f1, fe)
        x1, x2 = x1n, x2n
    best = np.minimum.reduce([f1, f2, f(np.zeros(n)), f(np.ones(n))])
    return best - L * (hi - lo), best


class NodeCollisionFilter:
    """Clearance of ladder nodes against the cell's obstacle columns (what the exact
    ``CollisionChecker.min_distances`` reports), batched: vectorised lower bounds decide
    most nodes; the rest go to the exact checker."""

    def __init__(self, checker: Any, robot: Any) -> None:
        self.checker = checker
        self.model = robot.model
        bodies = checker.bodies
        pairs: list[tuple[int, int]] = []
        for i, j in checker.pairs:
            a, b = bodies[i], bodies[j]
            # Obstacle column pairs: one side fixed in B (obstacle, stationary tool) or a
            # non-robot body; same rule as the checker's clearance columns.
            col = any(x.group != "robot" and not (x.group == "tool" and x.link >= 0)
                      for x in (a, b))
            if not col:
                continue
            if a.link >= 0 and b.link >= 0:
                pairs.append((i, j))  # two moving bodies (e.g. workpiece on flange): sphere
            elif a.link < 0 and b.link < 0:
                continue
            else:
                pairs.append((j, i) if a.link < 0 else (i, j))  # (moving, fixed)
        self.pairs = pairs

    @staticmethod
    def _center(R: np.ndarray, t: np.ndarray, b: Any) -> np.ndarray:
        c_loc = b.H_local[:3, :3] @ np.asarray(b.center, float) + b.H_local[:3, 3]
        if b.link < 0:
            return c_loc[None]
        Rl = R[b.link + 1]
        return (Rl.reshape(-1, 3) @ c_loc).reshape(-1, 3) + t[b.link + 1]

    def bounds(self, Q: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(n,) lower and upper bounds of the smallest obstacle-column distance of every row
        of Q. Bounding spheres give lower bounds; (capsule, box) pairs the sphere cannot
        clear by ``margin`` are solved as segment-box distances (both bounds, within 1e-6
        m); pairs without an upper bound leave it at inf (-> exact checker)."""
        import coal

        fk = _fk_stack(self.model, Q)
        if fk is None:
            return None
        R, t = fk
        bodies = self.checker.bodies
        lb = np.full(len(Q), np.inf)
        ub = np.full(len(Q), np.inf)
        centers: dict[int, np.ndarray] = {}
        for i, j in self.pairs:
            m, f = bodies[i], bodies[j]
            if i not in centers:
                centers[i] = self._center(R, t, m)
            cm = centers[i]
            if f.link < 0 and isinstance(f.geom, coal.Box):
                Rb, tb = f.H_local[:3, :3], f.H_local[:3, 3]
                h = np.asarray(f.geom.halfSide, float)
                d = np.linalg.norm(np.maximum(np.abs((cm - tb) @ Rb) - h, 0.0),
                                   axis=1) - m.radius
                if m.seg is not None:
                    u = np.flatnonzero(d <= margin)
                    if u.size:
                        Rl, tl = R[m.link + 1, u], t[m.link + 1, u]
                        P0 = Rl @ m.seg[0] + tl
                        P1 = Rl @ m.seg[1] + tl
                        lo_d, up_d = _segment_box_distance(P0, P1, Rb, tb, h)
                        d[u] = np.maximum(d[u], lo_d - m.seg[2])
                        np.minimum.at(ub, u, up_d - m.seg[2])
            else:
                d = np.linalg.norm(cm - self._center(R, t, f), axis=1) - m.radius - f.radius
            np.minimum(lb, d, out=lb)
        return lb, ub

    def free(self, Q: np.ndarray, min_distance: float) -> tuple[np.ndarray, int]:
        """(n,) True where every obstacle column is farther than ``min_distance``; and the
        number of nodes that needed the exact checker (bounds undecided)."""
        ok = np.ones(len(Q), dtype=bool)
        unsure_all: list[np.ndarray] = []
        for c0 in range(0, len(Q), _LB_CHUNK):
            c1 = min(c0 + _LB_CHUNK, len(Q))
            bd = self.bounds(Q[c0:c1], min_distance)
            if bd is None:
                unsure_all.append(np.arange(c0, c1))
                continue
            lb, ub = bd
            hit = ub <= min_distance  # an upper bound already collides
            ok[c0:c1] = ~hit
            unsure_all.append(c0 + np.flatnonzero((lb <= min_distance) & ~hit))
        unsure = np.concatenate(unsure_all) if unsure_all else np.zeros(0, dtype=int)
        for n in unsure:
            ok[n] = bool(np.min(self.checker.min_distances(Q[n]), initial=np.inf)
                         > min_distance)
        return ok, len(unsure)


# --------------------------------------------------------------------------- planner
def plan_graph(cell: Any, path: Any, process: ProcessSpec | None = None, **options: Any) -> Any:
    from cellsvc.planning.fast import cell_kinematics, joint_margin
    from cellsvc.planning.feasibility import classify_unreachable, collision_checker
    from cellsvc.planning.result import PlanFailure, PlanResult

    process = process or ProcessSpec()
    t0 = time.perf_counter()
    unknown = set(options) - set(GRAPH_DEFAULTS)
    if unknown:
        raise InvalidInput(f"unknown graph-planner options {sorted(unknown)}; known: "
                           f"{sorted(GRAPH_DEFAULTS)}", field=sorted(unknown)[0])
    ck, lo, hi = cell_kinematics(cell, options.get("q_min"), options.get("q_max"))
    robot = ck.robot
    opts = _options(options, bool(getattr(robot, "redundancy", 0)))
    poses = np.asarray(path.poses, dtype=float)
    N = len(poses)
    checker = collision_checker(cell, robot, process, opts["collision"])

    nodes = _ladder_nodes(ck, path, process, opts, lo, hi)
    t_ik = time.perf_counter() - t0
    Qn, pose_n = nodes["q"], nodes["pose"]
    n_limits = len(Qn)
    n_exact = 0
    if checker is not None and len(Qn):
        dm = process.collision.hard_min_distance
        keep, n_exact = NodeCollisionFilter(checker, robot).free(Qn, dm)
        Qn, pose_n = Qn[keep], pose_n[keep]
        samp, pen = nodes["sample"][keep], nodes["pen"][keep]
    else:
        samp, pen = nodes["sample"], nodes["pen"]
    t_nodes = time.perf_counter() - t0
    counts = np.bincount(pose_n, minlength=N)
    report: dict[str, Any] = {"q_dist": opts["q_dist"], "samples_per_segment": nodes["n_samples"],
                              "nodes_per_pose": counts.tolist(), "nodes_raw": nodes["n_raw"],
                              "nodes_pruned": nodes["n_raw"] - len(Qn),
                              "nodes_pruned_collision": n_limits - len(Qn),
                              "nodes_exact_collision_checks": n_exact,
                              "psi_step": opts["psi_step"], "filter_dist": opts["filter_dist"]}
    failure: PlanFailure | None = None
    empty = np.nonzero(counts == 0)[0]
    idx: np.ndarray | None = None
    t_dp = 0.0
    if len(empty):
        k = int(empty[0])
        c = classify_unreachable(robot, ck.flange_targets(poses[k:k + 1])[0], lo, hi)
        report["no_node_poses"] = empty.tolist()
        failure = PlanFailure(k, c["reason"], f"{len(empty)} poses have no valid sample within "
                              f"the tolerances; first at pose {k} ({c['reason']})",
                              constraint=c["constraint"], value=c["value"],
                              details={"no_ik_poses": empty.tolist()})
    else:
        td = time.perf_counter()
        offsets = np.concatenate([[0], np.cumsum(counts)])
        idx, dead_at, gap, _ = ladder_dp(
            Qn, pen, offsets, opts["q_dist"], float(opts["motion_weight"]),
            edge_cost=deviation_rate_cost(nodes["dev_all"][samp], poses, opts))
        t_dp = time.perf_counter() - td
        if idx is None:
            failure = PlanFailure(dead_at + 1, "continuity",
                                  f"no sampled joint path crosses pose {dead_at} -> "
                                  f"{dead_at + 1} (nearest {gap:.3f} rad, q_dist "
                                  f"{opts['q_dist']})", constraint="q_dist", value=gap)
    report["timings"] = {"ik_s": t_ik, "nodes_s": t_nodes, "dp_s": t_dp}
    if idx is None:
        report["timings"]["total_s"] = time.perf_counter() - t0
        return PlanResult(ok=False, planner="graph", q=np.empty((0, robot.dof)), report=report,
                          failure=failure)
    q = Qn[idx]
    dev = nodes["dev_all"][samp[idx]]
    clearance = None
    names: list[str] = []
    if checker is not None:
        tc = time.perf_counter()
        rep = checker.check_path(q, step=process.collision.interpolation_step,
                                 min_distance=process.collision.hard_min_distance)
        report["timings"]["path_collision_s"] = time.perf_counter() - tc
        hit = rep.first_collision
        clearance = np.asarray(rep.clearance)
        names = list(getattr(checker, "names", []) or [o.name for o in cell.obstacles])
        if hit is not None:
            failure = PlanFailure(int(hit), "collision", f"interpolated motion collides near "
                                  f"pose {int(hit)} ({rep.pair})", constraint="min_distance",
                                  value=float(rep.distance) if rep.distance is not None
                                  else None)
    m = joint_margin(q, lo, hi)
    report.update({"joint_margin": m.tolist(), "min_joint_margin": float(m.min()),
                   "motion": float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum()),
                   "max_abs_deviation": np.abs(dev).max(axis=0).tolist()})
    report["timings"]["total_s"] = time.perf_counter() - t0
    return PlanResult(ok=failure is None, planner="graph", q=q, deviations=dev,
                      clearance=clearance, obstacle_names=names, report=report, failure=failure)


# --------------------------------------------------------------------------- dynamic programme
def deviation_rate_cost(dev: np.ndarray, poses: np.ndarray, opts: dict[str, Any]
                        ) -> Any:
    """Edge cost/filter on the deviation change between adjacent poses (see GRAPH_DEFAULTS):
    ``f(k, i, j) -> (extra cost, keep)`` for edges from global node i (pose k - 1) to j."""
    w = float(opts.get("deviation_rate_weight") or 0.0)
    cap = opts.get("max_deviation_rate")
    if w <= 0 and cap is None:
        return None
    P = np.asarray(poses)
    ds = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1)
    # the path's own rotation counts as length at 0.1 m (a spin in place is a step too)
    c = np.einsum("nij,nij->n", P[:-1, :3, :3], P[1:, :3, :3])
    ds = np.maximum(ds + 0.1 * np.arccos(np.clip((c - 1.0) / 2.0, -1.0, 1.0)), 1e-4)
    scaled = np.asarray(dev, float) * np.array([10.0, 10.0, 10.0, 1.0, 1.0, 1.0])

    def f(k: int, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        d = scaled[j] - scaled[i]
        d[:, 3:] = (d[:, 3:] + np.pi) % (2 * np.pi) - np.pi  # free spins wrap
        step2 = np.einsum("ij,ij->i", d, d)
        keep = None
        if cap is not None:
            keep = np.sqrt(step2) <= float(cap) * ds[k - 1] + 1e-12
        return w * step2 / ds[k - 1], keep

    return f


def ladder_dp(Q: np.ndarray, pen: np.ndarray, offsets: np.ndarray, q_dist: float,
              motion_weight: float = 1.0, *, edge_cost: Any = None
              ) -> tuple[np.ndarray | None, int, float, float]:
    """Min-plus DP over the rungs Q[offsets[k]:offsets[k+1]] (flat node arrays).

    Minimises sum_k pen[node_k] + motion_weight * sum_k ||q_k+1 - q_k||_2 over paths with
    every step below q_dist. Edges come from a KD-tree radius query per rung pair (only the
    nodes still reachable), so the cost is O(edges). ``edge_cost(k, i, j) -> (extra, keep)``
    (global node indices of the edges into rung k) adds a cost per edge and may drop edges.
    Returns (global node indices per pose or None, last pose reached, nearest gap at the
    break, optimal cost).
    """
    from scipy.spatial import cKDTree

    def tree(X: np.ndarray) -> Any:
        # Sliding-midpoint, uncompacted trees: ~2x faster radius joins on ladder rungs.
        return cKDTree(X, leafsize=24, balanced_tree=False, compact_nodes=False)

    K = len(offsets) - 1
    cost = pen[offsets[0]:offsets[1]].astype(float).copy()
    back = np.full(len(Q), -1, dtype=np.int64)
    tree_b = tree(Q[offsets[0]:offsets[1]])
    for k in range(1, K):
        a0, b0, b1 = offsets[k - 1], offsets[k], offsets[k + 1]
        alive = np.flatnonzero(np.isfinite(cost))
        B = Q[b0:b1]
        tree_a = tree_b if len(alive) == len(cost) else tree(Q[a0 + alive])
        tree_b = tree(B)
        m = tree_a.sparse_distance_matrix(tree_b, q_dist, output_type="ndarray")
        if len(m):
            m = m[m["v"] < q_dist]
        if not len(m):
            gap = float(tree_b.query(Q[a0 + alive], k=1)[0].min()) if len(alive) else np.inf
            return None, k - 1, gap, np.inf
        i = alive[m["i"]]
        j = m["j"]
        tot = cost[i] + motion_weight * m["v"]
        if edge_cost is not None:
            extra, keep = edge_cost(k, a0 + i, b0 + j)
            tot = tot + extra
            if keep is not None:
                i, j, tot = i[keep], j[keep], tot[keep]
                if not len(i):
                    return None, k - 1, float(np.min(m["v"])), np.inf
        # Group minimum over the predecessors of each successor (unbuffered ufunc.at), then
        # the arg-min among the (few) edges attaining it; ties -> smallest predecessor index.
        new = np.full(b1 - b0, np.inf)
        np.minimum.at(new, j, tot)
        sel = np.flatnonzero(tot == new[j])
        sel = sel[np.lexsort((i[sel], j[sel]))]
        js = j[sel]
        first = sel[np.concatenate(([True], js[1:] != js[:-1]))]
        back[b0 + j[first]] = a0 + i[first]
        cost = new + pen[b0:b1]
    jbest = int(np.argmin(cost))
    best = float(cost[jbest])
    idx = np.empty(K, dtype=np.int64)
    idx[-1] = offsets[K - 1] + jbest
    for k in range(K - 1, 0, -1):
        idx[k - 1] = back[idx[k]]
    return idx, K - 1, 0.0, best


def _ladder_dp(layers_q: list[np.ndarray], layers_pen: list[np.ndarray], opts: dict[str, Any]
               ) -> tuple[list[int] | None, int, float]:
    """:func:`ladder_dp` on per-rung lists; returns per-rung local indices."""
    counts = np.array([len(x) for x in layers_q])
    offsets = np.concatenate([[0], np.cumsum(counts)])
    Q = np.concatenate([np.asarray(x, float).reshape(len(x), -1) for x in layers_q])
    idx, dead, gap, _ = ladder_dp(Q, np.concatenate(layers_pen), offsets, float(opts["q_dist"]),
                                  float(opts.get("motion_weight", 1.0)))
    if idx is None:
        return None, dead, gap
    return [int(g - offsets[k]) for k, g in enumerate(idx)], dead, gap


def ladder_dp_dense(layers_q: list[np.ndarray], layers_pen: list[np.ndarray], q_dist: float,
                    motion_weight: float = 1.0) -> tuple[list[int] | None, float]:
    """Reference DP with dense (n_k x n_k+1) edge matrices (tests); (local indices, cost)."""
    cost = np.asarray(layers_pen[0], float).copy()
    backs = []
    for k in range(1, len(layers_q)):
        A, B = layers_q[k - 1], layers_q[k]
        d = np.linalg.norm(A[:, None, :] - B[None, :, :], axis=2)
        tot = cost[:, None] + np.where(d < q_dist, motion_weight * d, np.inf)
        b = tot.argmin(axis=0)
        cost = tot[b, np.arange(len(B))] + layers_pen[k]
        backs.append(b)
    if not np.isfinite(cost).any():
        return None, np.inf
    j = int(np.argmin(cost))
    idx = [j]
    for b in reversed(backs):
        idx.append(int(b[idx[-1]]))
    return idx[::-1], float(cost[j])
