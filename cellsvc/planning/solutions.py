"""Solution sets of a path and the searches over them (pure numpy/scipy, no kinematics).

The IK solution sets Q_k (one (e_k, dof) array per path pose) are padded into one
(N, K, dof) tensor so that the nearest-neighbour step of thesis Algorithm 1 and the edge
weights of the layered graph (Remark 3) are computed for all poses at once. Used by the fast
planner, the failure diagnosis and the placement objective; it imports nothing of theirs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from cellsvc.errors import InvalidInput

_PAD = 1.0e6  # coordinate of padded (missing) solutions: farther than any q_dist
_CHUNK_ELEMS = 4_000_000  # max elements of one (chunk, K, K) distance block


# --------------------------------------------------------------------------- solution sets
def pad_solutions(sols: list[np.ndarray], dof: int | None = None,
                  q_min: np.ndarray | None = None, q_max: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Stack per-pose solution sets into Q (N, K, dof) (missing entries = _PAD) and counts (N,).

    With q_min/q_max, solutions outside those limits are dropped first. Vectorised: one
    concatenate and one scatter, no per-pose Python work beyond len().
    """
    if len(sols) == 0:
        raise InvalidInput("no poses", field="path.poses")
    lens = np.fromiter((len(s) if np.ndim(s) == 2 else 0 for s in sols), dtype=np.int64,
                       count=len(sols))
    if dof is None:
        nz = np.nonzero(lens)[0]
        dof = int(np.shape(sols[nz[0]])[1]) if len(nz) else 1
    N = len(sols)
    if lens.sum() == 0:
        return np.full((N, 1, dof), _PAD), np.zeros(N, dtype=np.int64)
    flat = np.concatenate([np.asarray(s, dtype=float).reshape(-1, dof) for s in sols
                           if np.ndim(s) == 2 and len(s)])
    pose = np.repeat(np.arange(N), lens)
    if q_min is not None and q_max is not None:
        ok = np.all((flat >= q_min - 1e-9) & (flat <= q_max + 1e-9), axis=1)
        if not ok.all():
            flat, pose = flat[ok], pose[ok]
    counts = np.bincount(pose, minlength=N).astype(np.int64)
    K = max(int(counts.max()), 1)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(pose)) - starts[pose]
    Q = np.full((N, K, dof), _PAD)
    Q[pose, slot] = flat
    return Q, counts


def joint_margin(Q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """(3.66) based margin: 1 - max_h |q_bar_h| (1 centred, 0 at a limit); works on (..., dof)."""
    qbar = (2.0 * Q - (q_max + q_min)) / (q_max - q_min)
    return 1.0 - np.max(np.abs(qbar), axis=-1)


MARGIN_THRESHOLD = 0.05  # rad (m for a prismatic joint): Cell.joint_margin_threshold default


def limit_distance(Q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """Distance of the nearest joint to its nearer limit (rad; m for a prismatic joint),
    min over the joints; works on (..., dof). What a software limit switch sees: the joint
    margin policy's threshold applies to this (the selection criterion is ``joint_margin``)."""
    return np.minimum(Q - q_min, q_max - Q).min(axis=-1)


@dataclass
class MarginCheck:
    """The joint-margin verdict of a joint path: its closest approach to a joint limit
    (``distance``, rad / m, at ``pose`` on ``joint``, 0-based) against ``threshold``."""

    distance: float
    pose: int
    joint: int
    threshold: float
    normalised: float  # min over the path of joint_margin (3.66), 1 centred, 0 at a limit

    @property
    def low(self) -> bool:
        # 1e-6 rad: a plan re-made with the limits pulled in by the threshold may sit on
        # those limits within the solvers' tolerance; that plan keeps the threshold
        return self.distance < self.threshold - 1e-6

    def message(self) -> str:
        d = np.degrees(self.distance)
        return (f"A{self.joint + 1} comes within {d:.2f}° ({self.distance:.4f} rad) of its "
                f"limit at pose {self.pose}, under the cell's joint margin threshold "
                f"{self.threshold:.3f} rad: a part tolerance may stop the program on a "
                "software limit switch")

    def to_dict(self) -> dict[str, Any]:
        return {"distance_rad": float(self.distance), "pose": int(self.pose),
                "joint": int(self.joint), "threshold_rad": float(self.threshold),
                "min_joint_margin": float(self.normalised), "low": bool(self.low),
                "message": self.message() if self.low else ""}


def margin_check(q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray,
                 threshold: float = MARGIN_THRESHOLD) -> MarginCheck:
    """The joint-margin verdict of one joint path q (N, dof); the one definition the
    planners, the summary, the report and the commissioning table use."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    lo, hi = np.asarray(q_min, dtype=float), np.asarray(q_max, dtype=float)
    per = np.minimum(q - lo, hi - q)  # (N, dof)
    k, j = np.unravel_index(int(np.argmin(per)), per.shape)
    return MarginCheck(float(per[k, j]), int(k), int(j), float(threshold),
                       float(joint_margin(q, lo, hi).min()))


def normalized_joints(Q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """q_bar of (3.66)."""
    return (2.0 * Q - (q_max + q_min)) / (q_max - q_min)


def layer_chunks(Q: np.ndarray) -> Any:
    """Yield (a, b, D2) with D2[i] = squared distances of transition a + i (K, K): row = node
    of layer a+i, column = node of layer a+i+1. Chunks bound memory to ~_CHUNK_ELEMS floats
    (an iiwa on a 5 deg arm-angle grid has K ~ 500 solutions per pose)."""
    N, K, _ = Q.shape
    sq = np.einsum("nkd,nkd->nk", Q, Q)
    step = max(1, _CHUNK_ELEMS // max(K * K, 1))
    for a in range(0, N - 1, step):
        b = min(N - 1, a + step)
        cross = np.matmul(Q[a:b], np.swapaxes(Q[a + 1 : b + 1], 1, 2))
        d = sq[a:b, :, None] + sq[a + 1 : b + 1, None, :] - 2.0 * cross
        np.maximum(d, 0.0, out=d)
        yield a, b, d


def layer_distances(Q: np.ndarray) -> np.ndarray:
    """All squared distances (N-1, K, K), [k,i,j] = |Q[k+1,j]-Q[k,i]|^2 (small inputs only)."""
    N, K, _ = Q.shape
    out = np.empty((max(N - 1, 0), K, K))
    for a, b, d in layer_chunks(Q):
        out[a:b] = d
    return out


def transition_d2(Q: np.ndarray, k: int) -> np.ndarray:
    """(K, K) squared distances of the transition k -> k+1."""
    d = (Q[k][:, None, :] - Q[k + 1][None, :, :]) ** 2
    return d.sum(axis=-1)


def nearest_next(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest neighbour in the next layer of every node and its squared distance, (N-1, K)."""
    N, K, _ = Q.shape
    nn = np.zeros((max(N - 1, 0), K), dtype=np.int64)
    dmin = np.zeros((max(N - 1, 0), K))
    for a, b, d in layer_chunks(Q):
        j = d.argmin(axis=2)
        nn[a:b] = j
        dmin[a:b] = np.take_along_axis(d, j[..., None], axis=2)[..., 0]
    return nn, dmin


# --------------------------------------------------------------------------- Algorithm 1
@dataclass
class ContinuousPaths:
    """Result of Algorithm 1 on one path.

    idx: (|C|, N) solution index per pose of every surviving sequence P_c (rows follow ``starts``).
    starts: (|C|,) start indices c in D_1 that survived.
    reached: (e_1,) number of poses each start solution reached before it was dropped.
    drop_distance: (e_1,) the nearest-neighbour distance that dropped it (nan if it survived).
    """

    idx: np.ndarray
    starts: np.ndarray
    reached: np.ndarray
    drop_distance: np.ndarray

    def paths(self, Q: np.ndarray) -> np.ndarray:
        """(|C|, N, dof) joint paths."""
        if len(self.starts) == 0:
            return np.empty((0, Q.shape[0], Q.shape[2]))
        return Q[np.arange(Q.shape[0])[None, :], self.idx]

    def distinct(self) -> np.ndarray:
        """Row indices of pairwise different sequences (two starts may merge onto one node)."""
        if len(self.idx) == 0:
            return np.empty(0, dtype=np.int64)
        _, first = np.unique(self.idx, axis=0, return_index=True)
        return np.sort(first)


def algorithm1(
    Q: np.ndarray, counts: np.ndarray, q_dist: float,
    nearest: tuple[np.ndarray, np.ndarray] | None = None,
) -> ContinuousPaths:
    """Thesis Algorithm 1 on padded solution sets Q (N, K, dof) with counts (N,)."""
    if not q_dist > 0:
        raise InvalidInput("q_dist must be > 0", field="q_dist")
    N = Q.shape[0]
    n1 = int(counts[0])
    if n1 == 0:
        e = np.empty(0, dtype=np.int64)
        return ContinuousPaths(np.empty((0, N), np.int64), e, e.copy(), np.empty(0))
    K = Q.shape[1]
    # Successor table: nearest neighbour in the next layer, or the sentinel K ("C <- C \\ c")
    # when it is q_dist or farther; the sentinel maps to itself.
    nn, dmin = nearest if nearest is not None else nearest_next(Q)
    nxt = np.full((max(N - 1, 0), K + 1), K, dtype=np.int64)
    nxt[:, :K] = np.where(dmin < q_dist * q_dist, nn, K)
    idx = np.empty((n1, N), dtype=np.int64)
    cur = np.arange(n1)
    idx[:, 0] = cur
    for k in range(N - 1):
        cur = nxt[k][cur]
        idx[:, k + 1] = cur
    dead = idx == K
    alive = ~dead[:, -1]
    reached = np.where(alive, N, dead.argmax(axis=1))
    drop = np.full(n1, np.nan)
    d = np.nonzero(~alive)[0]
    if len(d):
        k = reached[d]  # first pose not reached; the break is k-1 -> k
        drop[d] = np.sqrt(dmin[k - 1, idx[d, k - 1]])
    return ContinuousPaths(idx=idx[alive], starts=np.nonzero(alive)[0], reached=reached,
                           drop_distance=drop)


# --------------------------------------------------------------------------- layered graph
@dataclass
class GraphPath:
    """Best path through the layered graph (None fields when no path exists)."""

    found: bool
    idx: np.ndarray | None  # (N,) solution index per pose
    motion: float  # sum ||dq||_2
    min_margin: float  # min over poses of the (3.66) margin
    furthest_layer: int  # last pose index reachable from any start (N-1 when found)
    branch_switches: int = 0


def layered_graph(
    Q: np.ndarray,
    counts: np.ndarray,
    q_dist: float,
    *,
    objective: Literal["motion", "margin"] = "motion",
    margins: np.ndarray | None = None,
    node_ok: np.ndarray | None = None,
) -> GraphPath:
    """Shortest path over all IK solutions with edges ||dq|| < q_dist.

    objective "motion": minimum sum of ||dq||_2. "margin": maximise the minimum (3.66) margin
    along the path (bottleneck DP), then minimum motion among those paths.
    margins: (N, K) per-node margin (needed for "margin"); node_ok: (N, K) extra node mask
    (e.g. collision-free); invalid nodes are pruned before the search. Edge weights are
    computed chunk by chunk as the DP advances.
    """
    K = Q.shape[1]
    valid = np.arange(K)[None, :] < counts[:, None]
    if node_ok is not None:
        valid &= node_ok
    if objective == "margin":
        if margins is None:
            raise InvalidInput("margin objective needs node margins", field="objective")
        m = np.where(valid, margins, -np.inf)
        best = _bottleneck(Q, m, valid, q_dist)
        if best == -np.inf:
            return _motion_dp(Q, valid, q_dist, margins)
        # Keep only nodes at least as good as the optimal bottleneck, then minimise motion.
        return _motion_dp(Q, valid & (m >= best - 1e-12), q_dist, margins)
    if objective != "motion":
        raise InvalidInput(f"unknown objective {objective!r}; use 'motion' or 'margin'",
                           field="objective")
    return _motion_dp(Q, valid, q_dist, margins)


def _bottleneck(Q: np.ndarray, m: np.ndarray, valid: np.ndarray, q_dist: float) -> float:
    thr = q_dist * q_dist
    K = m.shape[1]
    B = m[0].copy()
    neg = np.full((K, K), -np.inf)
    for a, b, d in layer_chunks(Q):
        E = (d < thr) & valid[a + 1 : b + 1, None, :]
        for i in range(b - a):
            cand = np.where(E[i], B[:, None], neg).max(axis=0)
            B = np.minimum(cand, m[a + i + 1])
    best = float(B.max())
    return best if np.isfinite(best) else -np.inf


def _motion_dp(
    Q: np.ndarray, valid: np.ndarray, q_dist: float, margins: np.ndarray | None
) -> GraphPath:
    """Minimum-motion path: Dijkstra (scipy.sparse.csgraph, compiled) on the layered DAG.

    Node k*K + j is solution j of pose k; a virtual source joins every valid start node.
    Only edges below q_dist between valid nodes are built, chunk by chunk.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    N, K = valid.shape
    thr = q_dist * q_dist
    src = N * K
    rows: list[np.ndarray] = [np.full(int(valid[0].sum()), src)]
    cols: list[np.ndarray] = [np.nonzero(valid[0])[0]]
    wts: list[np.ndarray] = [np.full(len(cols[0]), 1e-12)]
    for a, b, d in layer_chunks(Q):
        e = (d < thr) & valid[a:b, :, None] & valid[a + 1 : b + 1, None, :]
        kk, i, j = np.nonzero(e)
        rows.append((a + kk) * K + i)
        cols.append((a + kk + 1) * K + j)
        # +1e-12: csgraph must see zero-length moves (identical solutions) as edges.
        wts.append(np.sqrt(d[kk, i, j]) + 1e-12)
    G = coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))),
                   shape=(src + 1, src + 1)).tocsr()
    dist, pred = dijkstra(G, directed=True, indices=src, return_predecessors=True)
    reach = np.isfinite(dist[:src]).reshape(N, K)
    alive = reach.any(axis=1)
    if not alive.all():
        return GraphPath(False, None, np.inf, -np.inf, int(np.argmin(alive)) - 1)
    last = dist[(N - 1) * K : N * K]
    j = int(np.argmin(last))
    idx = np.empty(N, dtype=np.int64)
    node = (N - 1) * K + j
    for k in range(N - 1, -1, -1):
        idx[k] = node - k * K
        node = pred[node]
    mm = float(margins[np.arange(N), idx].min()) if margins is not None else float("nan")
    return GraphPath(True, idx, float(last[j] - 1e-12 * N), mm, N - 1)


def forward_reach(Q: np.ndarray, valid: np.ndarray, q_dist: float) -> np.ndarray:
    """(N, K) bool: node reachable from some start through edges < q_dist."""
    N, K = valid.shape
    R = np.zeros((N, K), dtype=bool)
    R[0] = valid[0]
    thr = q_dist * q_dist
    for a, b, d in layer_chunks(Q):
        for i in range(b - a):
            k = a + i
            R[k + 1] = valid[k + 1] & ((d[i] < thr) & R[k][:, None]).any(axis=0)
    return R


# --------------------------------------------------------------------------- one path
@dataclass
class FastSolution:
    """Everything the fast planner knows about one manufacturing path."""

    Q: np.ndarray  # (N, K, dof) padded IK solutions
    counts: np.ndarray  # (N,) e_k
    alg1: ContinuousPaths
    graph: GraphPath
    margins: np.ndarray  # (N, K) (3.66) margin per node
    timings: dict[str, float] = field(default_factory=dict)

    def alg1_paths(self) -> np.ndarray:
        return self.alg1.paths(self.Q)

    def graph_path(self) -> np.ndarray | None:
        if not self.graph.found or self.graph.idx is None:
            return None
        return self.Q[np.arange(self.Q.shape[0]), self.graph.idx]


def solve_sets(
    sols: list[np.ndarray],
    q_min: np.ndarray,
    q_max: np.ndarray,
    q_dist: float,
    *,
    objective: Literal["motion", "margin"] = "motion",
    node_ok: np.ndarray | None = None,
    run_graph: bool = True,
) -> FastSolution:
    """Algorithm 1 and the layered graph on given IK solution sets (pure, no kinematics)."""
    t0 = time.perf_counter()
    dof = len(q_min)
    # Tighter limits than the robot's (e.g. thesis q3 >= 60 deg) filter the solution sets.
    Q, counts = pad_solutions(sols, dof, q_min, q_max)
    t1 = time.perf_counter()
    nearest = nearest_next(Q)
    t2 = time.perf_counter()
    a1 = algorithm1(Q, counts, q_dist, nearest)
    t3 = time.perf_counter()
    margins = joint_margin(Q, q_min, q_max)
    if run_graph:
        g = layered_graph(Q, counts, q_dist, objective=objective, margins=margins,
                          node_ok=node_ok)
        if g.found and g.idx is not None:
            # Transitions of the graph path that are not Algorithm 1's nearest-neighbour step.
            g.branch_switches = int(np.sum(nearest[0][np.arange(len(g.idx) - 1), g.idx[:-1]]
                                           != g.idx[1:]))
    else:
        g = GraphPath(False, None, np.inf, -np.inf, -1)
    t4 = time.perf_counter()
    return FastSolution(Q, counts, a1, g, margins, timings={
        "pad_s": t1 - t0, "nearest_s": t2 - t1, "algorithm1_s": t3 - t2, "graph_s": t4 - t3})


def path_motion(P: np.ndarray) -> float:
    """Sum of ||dq||_2 along a joint path (N, dof)."""
    return float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum()) if len(P) > 1 else 0.0
