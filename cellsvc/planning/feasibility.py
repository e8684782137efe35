"""Why a path cannot be executed: per-pose classification, failure diagnosis, feasibility map.

The feasibility map is pose index x a sampled rotation about z_M (or a sampled tolerance
value of any axis); each cell is coded reachable / joint limit / reach / singularity /
collision, and the solution a planner chose can be drawn on it. "joint limit" and "reach"
are told apart by an unconstrained damped-least-squares IK on the real kinematics (pinocchio
FK/Jacobian): if the pose can be reached ignoring the joint limits, the limits are to blame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cellsvc.errors import InvalidInput
from cellsvc.transforms import rot_x, rot_y, rot_z

CODES = {"reachable": 0, "singularity": 1, "joint_limit": 2, "reach": 3, "collision": 4}
LABELS = {v: k for k, v in CODES.items()}
_AXIS_INDEX = {"x": 0, "y": 1, "z": 2, "rx": 3, "ry": 4, "rz": 5}


# --------------------------------------------------------------------------- collision hook
def collision_checker(cell: Any, robot: Any, process: Any = None, flag: bool | None = None
                      ) -> Any:
    """The optional python-fcl checker of ``cellsvc.planning.collision`` (None when off).

    flag None: on when the cell has obstacles and the process (if any) enables collision.
    """
    if flag is False:
        return None
    if flag is None:
        enabled = process is None or getattr(process, "collision", None) is None or \
            process.collision.enabled
        if not (cell.obstacles and enabled):
            return None
    try:
        from cellsvc.planning.collision import CollisionChecker  # written by issue 6
    except ImportError:
        if flag:
            raise InvalidInput("collision checking requested but cellsvc.planning.collision "
                               "is not available", field="collision") from None
        return None
    return CollisionChecker(cell, robot)


# --------------------------------------------------------------------------- unconstrained IK
def _rotvec(R: np.ndarray) -> np.ndarray:
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    a = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if a < 1e-9:
        return 0.5 * w
    if np.pi - a < 1e-6:
        # Near pi: axis from the symmetric part.
        M = (R + np.eye(3)) / 2.0
        axis = M[:, int(np.argmax(np.diag(M)))]
        return a * axis / np.linalg.norm(axis)
    return a * w / (2.0 * np.sin(a))


def unconstrained_ik(robot: Any, H_B_E: np.ndarray, seed: np.ndarray, iters: int = 40,
                     tol: float = 1e-6, damping: float = 1e-3) -> tuple[np.ndarray, bool]:
    """Damped least squares on robot.fk / robot.jacobian, joint limits ignored."""
    q = np.asarray(seed, dtype=float).copy()
    for _ in range(iters):
        H = robot.fk(q)
        e = np.concatenate([H_B_E[:3, 3] - H[:3, 3], _rotvec(H_B_E[:3, :3] @ H[:3, :3].T)])
        if np.linalg.norm(e[:3]) < tol and np.linalg.norm(e[3:]) < tol:
            return q, True
        J = robot.jacobian(q)
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), e)
        n = np.linalg.norm(dq)
        if n > 0.5:  # trust region: keep the step local
            dq *= 0.5 / n
        q = q + dq
    H = robot.fk(q)
    e = np.concatenate([H_B_E[:3, 3] - H[:3, 3], _rotvec(H_B_E[:3, :3] @ H[:3, :3].T)])
    return q, bool(np.linalg.norm(e[:3]) < 1e-4 and np.linalg.norm(e[3:]) < 1e-3)


def _seeds(robot: Any, q_min: np.ndarray, q_max: np.ndarray, extra: list[np.ndarray]
           ) -> list[np.ndarray]:
    mid = 0.5 * (q_min + q_max)
    out = [np.asarray(s, dtype=float) for s in extra]
    out.append(np.clip(np.zeros(robot.dof), q_min, q_max))
    out.append(mid)
    rng = np.random.default_rng(0)  # fixed seed: deterministic diagnosis
    for _ in range(2):
        out.append(rng.uniform(q_min, q_max))
    return out


def classify_unreachable(robot: Any, H_B_E: np.ndarray, q_min: np.ndarray, q_max: np.ndarray,
                         seeds: list[np.ndarray] | None = None) -> dict[str, Any]:
    """Why a pose has no IK solution within the limits: 'joint_limit' (which joint, value) or
    'reach'."""
    for s in _seeds(robot, q_min, q_max, seeds or []):
        q, ok = unconstrained_ik(robot, H_B_E, s)
        if ok:
            # Wrap revolute joints into range where a 2*pi turn helps, then find the worst joint.
            q = _wrap_into(q, q_min, q_max)
            over = np.maximum(q - q_max, 0.0) + np.maximum(q_min - q, 0.0)
            j = int(np.argmax(over))
            if over[j] <= 1e-9:  # the numeric solution is within the limits after all
                return {"reason": "joint_limit", "constraint": None, "value": 0.0, "q": q}
            return {"reason": "joint_limit", "constraint": f"q{j + 1}", "value": float(q[j]),
                    "q": q}
    dist = float(np.linalg.norm(H_B_E[:3, 3]))
    return {"reason": "reach", "constraint": "distance_from_base", "value": dist, "q": None}


def _wrap_into(q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    q = q.copy()
    for h in range(len(q)):
        best = q[h]
        for t in (-2, -1, 0, 1, 2):
            v = q[h] + 2 * np.pi * t
            if q_min[h] <= v <= q_max[h]:
                best = v
                break
        q[h] = best
    return q


# --------------------------------------------------------------------------- diagnosis
def diagnose_failure(ck: Any, poses: np.ndarray, sol: Any, q_min: np.ndarray, q_max: np.ndarray,
                     q_dist: float, max_items: int = 5) -> Any:
    """PlanFailure for a path without a continuous solution: the first pose without IK (and
    why), else the first transition that no continuous path crosses (and why)."""
    from cellsvc.planning.fast import forward_reach, layer_chunks, transition_d2
    from cellsvc.planning.result import PlanFailure

    robot = ck.robot
    counts = sol.counts
    N, K, _ = sol.Q.shape
    H = ck.flange_targets(poses)
    no_ik = np.nonzero(counts == 0)[0]
    details: dict[str, Any] = {"no_ik_poses": no_ik.tolist(), "breaks": []}
    valid = np.arange(K)[None, :] < counts[:, None]
    thr = q_dist * q_dist
    # Transitions that no pair of solutions crosses (hard breaks), independent of the start.
    hard: list[int] = []
    for a, b, d in layer_chunks(sol.Q):
        edge = ((d < thr) & valid[a:b, :, None] & valid[a + 1:b + 1, None, :]).any(axis=(1, 2))
        hard += [a + i for i in np.nonzero(~edge)[0].tolist()
                 if counts[a + i] and counts[a + i + 1]]
    details["hard_breaks"] = hard[:max_items]
    unreached = []
    # Classify a few representative unreachable poses (first, and the first of each run).
    runs = [int(k) for i, k in enumerate(no_ik) if i == 0 or no_ik[i - 1] != k - 1]
    for k in runs[:max_items]:
        seeds = [sol.Q[j, 0] for j in (k - 1, k + 1) if 0 <= j < N and counts[j]]
        c = classify_unreachable(robot, H[k], q_min, q_max, seeds)
        unreached.append({"pose": int(k), "reason": c["reason"], "constraint": c["constraint"],
                          "value": c["value"]})
    details["no_ik"] = unreached
    if len(no_ik):
        u = unreached[0]
        return PlanFailure(int(no_ik[0]), u["reason"],
                           f"{len(no_ik)} of {N} poses have no IK solution within the joint "
                           f"limits; first at pose {int(no_ik[0])} ({u['reason']}"
                           + (f", {u['constraint']} = {u['value']:.3f}" if u["constraint"] else "")
                           + ")",
                           constraint=u["constraint"], value=u["value"], details=details)
    R = forward_reach(sol.Q, valid, q_dist)
    alive = R.any(axis=1)
    if alive.all():  # reachable to the end: the search was restricted (e.g. node masks)
        return PlanFailure(None, "continuity", "no continuous joint path found",
                           details=details)
    k = int(np.argmin(alive)) - 1  # last layer with reachable nodes
    ends = sol.Q[k][R[k]]
    gap = float(np.sqrt(transition_d2(sol.Q, k)[R[k]][:, valid[k + 1]].min()))
    # Why: continue the reachable configurations numerically without limits.
    reason, constraint, value = "continuity", "q_dist", gap
    for q0 in ends[:8]:
        q1, ok = unconstrained_ik(robot, H[k + 1], q0, iters=40)
        if ok and np.linalg.norm(q1 - q0) < q_dist:
            over = np.maximum(q1 - q_max, 0.0) + np.maximum(q_min - q1, 0.0)
            if over.max() > 0:
                j = int(np.argmax(over))
                reason, constraint, value = "joint_limit", f"q{j + 1}", float(q1[j])
                break
    if reason == "continuity":
        sig = [robot.singularity(q)["sigma_min"] for q in ends[:8]]
        if sig and min(sig) < 1e-2:
            reason, constraint, value = "singularity", "sigma_min", float(min(sig))
    details["breaks"].append({"transition": [k, k + 1], "reason": reason,
                              "constraint": constraint, "value": value, "gap": gap})
    return PlanFailure(k + 1, reason,
                       f"no continuous joint path crosses pose {k} -> {k + 1} "
                       f"(nearest solution {gap:.3f} rad away, q_dist {q_dist}); cause: {reason}"
                       + (f" ({constraint} = {value:.3f})" if constraint else ""),
                       constraint=constraint, value=value, details=details)


# --------------------------------------------------------------------------- feasibility map
@dataclass
class FeasibilityMap:
    """codes[i, j]: CODES value of sample ``values[i]`` of ``axis`` at pose ``poses[j]``."""

    axis: str
    values: np.ndarray
    poses: np.ndarray
    codes: np.ndarray
    n_solutions: np.ndarray
    chosen: np.ndarray | None = None  # (len(poses),) chosen axis value per pose column
    labels: dict[int, str] = field(default_factory=lambda: dict(LABELS))

    def fraction(self, label: str) -> float:
        return float(np.mean(self.codes == CODES[label]))

    def to_dict(self) -> dict[str, Any]:
        return {"axis": self.axis, "values": self.values.tolist(), "poses": self.poses.tolist(),
                "codes": self.codes.tolist(), "n_solutions": self.n_solutions.tolist(),
                "chosen": None if self.chosen is None else self.chosen.tolist(),
                "labels": {str(k): v for k, v in self.labels.items()}}

    def to_png(self, title: str | None = None) -> bytes:
        """The map as PNG bytes: pose (x) against the sampled axis value (y), each cell
        coloured by why it is (not) reachable, the plan's chosen value drawn on top."""
        import io

        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.colors import BoundaryNorm, ListedColormap

        cmap = ListedColormap(["#2c7fb8", "#fdae61", "#d7191c", "#7f7f7f", "#984ea3"])
        norm = BoundaryNorm(np.arange(-0.5, 5.5, 1.0), cmap.N)
        fig, ax = plt.subplots(figsize=(8.5, 3.6), dpi=100)
        rot = self.axis.startswith("r")
        scale = 180 / np.pi if rot else 1000.0
        unit = "deg" if rot else "mm"
        vals = self.values * scale
        half = (vals[1] - vals[0]) / 2 if len(vals) > 1 else 1.0
        ext = [self.poses[0] - 0.5, self.poses[-1] + 0.5, vals[0] - half, vals[-1] + half]
        im = ax.imshow(self.codes, aspect="auto", origin="lower", cmap=cmap, norm=norm,
                       extent=ext, interpolation="nearest")
        if self.chosen is not None:
            ax.plot(self.poses, self.chosen * scale, "w-", lw=2.4)
            ax.plot(self.poses, self.chosen * scale, "k--", lw=1.1, label="the plan's choice")
            ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
        cb = fig.colorbar(im, ax=ax, ticks=range(5))
        human = {"reachable": "reachable", "singularity": "near a singularity",
                 "joint_limit": "outside joint limits", "reach": "out of reach",
                 "collision": "in collision"}
        cb.ax.set_yticklabels([human.get(LABELS[i], LABELS[i]) for i in range(5)], fontsize=8)
        ax.set_xlabel("pose index along the path")
        what = "rotation about the tool axis" if self.axis == "rz" else f"offset along {self.axis}"
        ax.set_ylabel(f"{what} ({unit})", fontsize=9)
        share = self.fraction("reachable")
        ax.set_title(title or f"Feasibility: {share:.0%} of pose × {self.axis} samples "
                     "reachable", fontsize=10)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        plt.close(fig)
        return buf.getvalue()

    def save_png(self, path: str, title: str | None = None) -> str:
        with open(path, "wb") as f:
            f.write(self.to_png(title))
        return path


def _axis_delta(axis: str, v: float) -> np.ndarray:
    D = np.eye(4)
    i = _AXIS_INDEX[axis]
    if i < 3:
        D[i, 3] = v
    else:
        D[:3, :3] = (rot_x, rot_y, rot_z)[i - 3](v)
    return D


def feasibility_map(
    cell: Any,
    path: Any,
    *,
    axis: str = "rz",
    values: np.ndarray | None = None,
    step: float = np.deg2rad(10.0),
    max_poses: int = 120,
    plan: Any = None,
    q_min: Any = None,
    q_max: Any = None,
    sing_tol: float = 1e-3,
    classify_limits: bool = True,
    collision: bool | None = None,
    process: Any = None,
) -> FeasibilityMap:
    """Feasibility map of ``path``: every (sampled) pose x every sampled value of ``axis``.

    values default: rotation axes every ``step`` over [-pi, pi); translation axes need values.
    plan: a PlanResult whose deviations are drawn as the chosen solution.
    """
    from cellsvc.planning.fast import cell_kinematics

    if axis not in _AXIS_INDEX:
        raise InvalidInput(f"axis must be one of {sorted(_AXIS_INDEX)}", field="axis")
    if values is None:
        if _AXIS_INDEX[axis] < 3:
            raise InvalidInput("translation axes need explicit values (m)", field="values")
        values = np.arange(-np.pi, np.pi - 1e-9, step)
    values = np.asarray(values, dtype=float)
    ck, lo, hi = cell_kinematics(cell, q_min, q_max)
    robot = ck.robot
    poses = np.asarray(path.poses, dtype=float)
    N = len(poses)
    cols = np.unique(np.linspace(0, N - 1, min(N, max_poses)).round().astype(int))
    checker = collision_checker(cell, robot, process, collision)
    codes = np.zeros((len(values), len(cols)), dtype=np.int8)
    nsol = np.zeros((len(values), len(cols)), dtype=np.int16)
    for i, v in enumerate(values):
        Hs = poses[cols] @ _axis_delta(axis, v)
        H_B_E = ck.flange_targets(Hs)
        sols = robot.ik_batch(H_B_E)
        for j, s in enumerate(sols):
            s = np.asarray(s, dtype=float).reshape(-1, robot.dof)
            s = s[np.all((s >= lo - 1e-9) & (s <= hi + 1e-9), axis=1)] if len(s) else s
            nsol[i, j] = len(s)
            if len(s) == 0:
                if classify_limits:
                    seeds = [np.asarray(x).reshape(-1, robot.dof)[0] for x in sols
                             if np.size(x)][:1]
                    c = classify_unreachable(robot, H_B_E[j], lo, hi, seeds)
                    codes[i, j] = CODES[c["reason"]]
                else:
                    codes[i, j] = CODES["reach"]
                continue
            if len(s) > 16:
                # A redundant robot has hundreds of solutions per cell (psi grid x
                # branches), mostly near-duplicates: one per 0.5 rad joint-space cell
                # (vectorised; the greedy (3.64) filter costs more than the checks).
                _, first = np.unique(np.floor(s / 0.5).astype(np.int64), axis=0,
                                     return_index=True)
                s = s[np.sort(first)]
            # A cell is reachable if ANY solution is collision-free and regular: stop at
            # the first one (checking every solution made iiwa maps take minutes).
            code, any_free = None, False
            for q in s:
                if checker is not None and np.min(checker.min_distances(q)) <= 0.0:
                    continue
                any_free = True
                if robot.singularity(q)["sigma_min"] >= sing_tol:
                    code = CODES["reachable"]
                    break
            if code is None:
                code = CODES["singularity"] if any_free else CODES["collision"]
            codes[i, j] = code
    chosen = None
    if plan is not None and getattr(plan, "deviations", None) is not None and len(plan.q):
        chosen = np.asarray(plan.deviations)[cols, _AXIS_INDEX[axis]]
    return FeasibilityMap(axis, values, cols, codes, nsol, chosen)
