"""Whole-program clearance: every motion of a timed trajectory, and of a written program.

:func:`check_timed` verifies the timed trajectory (process, approach/retract, transitions,
free moves and the home moves): the cubic Hermite motion between the knots is put on a time
grid whose intervals move no body point by more than a quarter of the safety distance
(chord of the joint step plus the spline's deviation from it, ``max|q''| h^2 / 4``, with the
Lipschitz bound of :mod:`cellsvc.planning.motion_check`), and sampled on it by conservative
advancement: near an obstacle the samples are at most half the safety distance of body
motion apart, far from it a sample proves the whole stretch up to its own clearance. Every
sample must hold the safety distance; the report gives the smallest sampled clearance and
the guaranteed continuous one per segment of the program.

:func:`check_points` does the same for the points a post-processor wrote, joint-linear
between them (what the controller model in ``postprocessors.controller_sim`` moves on:
synchronised axes on the chord), from home and back to home when the program does.

A violation raises :class:`~cellsvc.errors.Infeasible` with the time (or the written
point), the move, the pair and the depth below the safety distance.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from cellsvc.errors import Infeasible
from cellsvc.planning import motion_check as mc

if TYPE_CHECKING:
    from cellsvc.timing.trajectory import TimedTrajectory


@dataclass
class ProgramClearance:
    ok: bool
    safety_m: float
    min_clearance_m: float  # smallest sampled
    guaranteed_m: float  # continuous lower bound between samples
    pair: tuple[str, str] | None
    samples: int
    grid: int
    check_s: float
    per_segment: list[dict[str, Any]] = field(default_factory=list)
    first_violation: dict[str, Any] | None = None
    sample_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sample_d: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "safety_distance_m": self.safety_m,
                "min_clearance_m": self.min_clearance_m, "guaranteed_m": self.guaranteed_m,
                "pair": list(self.pair) if self.pair else None, "samples": self.samples,
                "grid_points": self.grid, "check_s": self.check_s,
                "segments": self.per_segment, "first_violation": self.first_violation}

    def viewer_data(self, cap: float = 0.25) -> dict[str, list[float]]:
        """Sampled clearance over time (m, capped: beyond ``cap`` the value is a bound)."""
        return {"t": [round(float(t), 4) for t in self.sample_t],
                "clearance_m": [round(float(min(d, cap)), 5) for d in self.sample_d]}


def _hermite_acc_bound(traj: TimedTrajectory) -> np.ndarray:
    """(M-1, dof) max |q''| on each knot interval (linear in time: the larger end)."""
    t, q, qd = traj.t, traj.q, traj.qd
    h = np.diff(t)[:, None]
    p0, p1, m0, m1 = q[:-1], q[1:], qd[:-1] * h, qd[1:] * h
    a0 = (-6 * p0 - 4 * m0 + 6 * p1 - 2 * m1) / (h * h)
    a1 = (6 * p0 + 2 * m0 - 6 * p1 + 4 * m1) / (h * h)
    return np.maximum(np.abs(a0), np.abs(a1))


def timed_grid(traj: TimedTrajectory, reach: np.ndarray, spacing: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times (G,), configurations (G, dof), interval displacement bounds (G-1,))."""
    if len(traj.t) < 2:
        return traj.t.copy(), traj.q.copy(), np.zeros(0)
    A = _hermite_acc_bound(traj)
    h = np.diff(traj.t)
    D = mc.displacement(np.diff(traj.q, axis=0), reach) + (A * (h * h)[:, None] / 4) @ reach
    m = np.maximum(1, np.ceil(D / spacing).astype(int))
    # the spline may bulge beyond its chord within an interval: refine until the bound of
    # every sub-interval is below the spacing (the h^2 term shrinks with the sub-interval)
    for _ in range(4):
        hs = h / m
        Ds = (mc.displacement(np.diff(traj.q, axis=0), reach) / m
              + (A * (hs * hs)[:, None] / 4) @ reach) * 2.0  # 2x: the chord is not uniform
        more = Ds > spacing
        if not more.any():
            break
        m = np.where(more, m * 2, m)
    ts = np.concatenate([traj.t[:1]] + [np.linspace(a, b, k + 1)[1:] for a, b, k in
                                        zip(traj.t[:-1], traj.t[1:], m, strict=True)])
    Q, _, _ = traj.evaluate(ts)
    Q[np.searchsorted(ts, traj.t)] = traj.q  # knots exactly
    k_of = np.clip(np.searchsorted(traj.t, ts[1:], side="left") - 1, 0, len(h) - 1)
    hs = np.diff(ts)
    steps = mc.displacement(np.diff(Q, axis=0), reach) + (A[k_of] * (hs * hs)[:, None] / 4
                                                         ) @ reach
    return ts, Q, steps


def _segment_at(traj: TimedTrajectory, t: float) -> tuple[int, str]:
    for i, s in enumerate(traj.segments):
        if traj.t[s.start] - 1e-12 <= t <= traj.t[min(s.stop, len(traj.t) - 1)] + 1e-12:
            return i, describe_segment(traj, i)
    return -1, "the program"


def describe_segment(traj: TimedTrajectory, i: int) -> str:
    s = traj.segments[i]
    label = (traj.report.get("free_move_labels") or {}).get(i) if traj.report else None
    if label:
        return f"free move {label}"
    what = s.kind if s.name in (None, s.kind) else f"{s.kind} {s.name!r}"
    return f"{what} (segment {i})"


def check_timed(traj: TimedTrajectory, checker: Any, safety: float,
                reach: np.ndarray | None = None) -> ProgramClearance:
    """Clearance of the whole timed trajectory (module docstring); no exception."""
    t0 = time.perf_counter()
    r = mc.body_reach(checker) if reach is None else reach
    floor = max(0.5 * safety, 5e-4)
    ts, Q, steps = timed_grid(traj, r, 0.5 * floor)
    res = mc.check_grid(checker, Q, steps, safety, floor, stop_at_first=False)
    st = ts[res.sample_index]
    per: list[dict[str, Any]] = []
    for i, s in enumerate(traj.segments):
        a, b = traj.t[s.start], traj.t[min(s.stop, len(traj.t) - 1)]
        inside = (st >= a - 1e-12) & (st <= b + 1e-12)
        dmin = float(res.sample_distance[inside].min()) if inside.any() else float("inf")
        per.append({"segment": i, "kind": s.kind, "name": s.name, "method": s.method,
                    "t0_s": float(a), "t1_s": float(b), "min_clearance_m": dmin,
                    "move": describe_segment(traj, i)})
    first = None
    if not res.ok:
        bad = res.sample_distance < safety
        k = int(np.argmax(bad))
        tb = float(st[k])
        i_seg, what = _segment_at(traj, tb)
        d_k, p_k = mc.lower_bound(checker, Q[res.sample_index[k]], safety)
        first = {"t_s": tb, "segment": i_seg, "move": what,
                 "pair": mc.pair_names(checker, p_k), "clearance_m": d_k,
                 "depth_m": float(safety - d_k)}
    return ProgramClearance(res.ok, safety, res.min_distance, res.guaranteed, res.pair,
                            res.samples, len(ts), time.perf_counter() - t0, per, first,
                            st, res.sample_distance)


def refusal(rep: ProgramClearance, source: str) -> Infeasible:
    """The Infeasible of a failed check: time or point, move, pair, depth."""
    f = rep.first_violation or {}
    pair = f.get("pair")
    where = (f"at t = {f['t_s']:.3f} s" if "t_s" in f else f"between written points "
             f"{f.get('point')} and {f.get('point', 0) + 1}")
    pair_s = f"{pair[0]} / {pair[1]}" if pair else "?"
    d = float(f.get("clearance_m", rep.min_clearance_m))
    return Infeasible(
        f"{source}: {where} in {f.get('move', 'the program')} the pair {pair_s} is "
        f"{d * 1e3:.2f} mm apart ({(rep.safety_m - d) * 1e3:.2f} mm inside the safety "
        f"distance {rep.safety_m * 1e3:.1f} mm)",
        details={"constraint": "program_clearance", "source": source, **f,
                 "pair": list(pair) if pair else None, "safety_distance_m": rep.safety_m})


def check_points(points_rad: np.ndarray, checker: Any, safety: float,
                 kinds: list[str] | None = None, reach: np.ndarray | None = None
                 ) -> ProgramClearance:
    """Clearance of the joint-linear motion through written points (model rad, in
    execution order, home first and last where the program moves there)."""
    t0 = time.perf_counter()
    r = mc.body_reach(checker) if reach is None else reach
    floor = max(0.5 * safety, 5e-4)
    grid, steps, rows = mc.linear_grid(np.asarray(points_rad, float), r, 0.5 * floor)
    res = mc.check_grid(checker, grid, steps, safety, floor, stop_at_first=False)
    first = None
    if not res.ok:
        bad = res.sample_distance < safety
        g = int(res.sample_index[int(np.argmax(bad))])
        k = int(np.searchsorted(rows, g, side="right")) - 1
        d_k, p_k = mc.lower_bound(checker, grid[g], safety)
        kind = kinds[min(k, len(kinds) - 1)] if kinds else "motion"
        first = {"point": k, "move": f"the {kind} move into point {k + 1}",
                 "pair": mc.pair_names(checker, p_k), "clearance_m": d_k,
                 "depth_m": float(safety - d_k)}
    return ProgramClearance(res.ok, safety, res.min_distance, res.guaranteed, res.pair,
                            res.samples, len(grid), time.perf_counter() - t0, [], first)


def written_motion(target: str, files: dict[str, str], robot: Any) -> tuple[np.ndarray,
                                                                            list[str]]:
    """The joint points (model rad) a written KRL / Sunrise program moves through, home
    first and last when it has one, with the kind of each move (from the parser)."""
    from postprocessors import parse

    prog = parse(target, files)
    pts = np.asarray(prog.points_deg, float)
    Q = robot.from_controller(pts[:, :robot.dof])
    kinds = [mv.get("kind", "motion") for mv in (prog.structure.get("timeline") or [])]
    kinds = ["start", *kinds] if kinds else ["motion"] * len(Q)
    if prog.home is not None:
        home_deg = np.asarray(prog.home, float)
        if target == "kuka_sunrise" or prog.unit == "rad":
            home_deg = np.degrees(home_deg)
        h = robot.from_controller(home_deg[:robot.dof])
        Q = np.vstack([h[None], Q, h[None]])
        kinds = ["home", *kinds, "home"]
    return Q, kinds
