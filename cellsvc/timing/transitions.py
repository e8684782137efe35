"""Jerk-limited free moves with Ruckig (offline): home -> approach, retract -> next approach,
return home.

A Ruckig trajectory is piecewise cubic in time (constant jerk per phase and joint). We put
knots at the union of every joint's phase switch times, so the cubic Hermite interpolation
of ``TimedTrajectory`` reproduces it exactly between knots, and the end state is set to the
requested target exactly.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from cellsvc.errors import Infeasible


@dataclass
class Move:
    t: np.ndarray  # (M,) from 0
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def ruckig_move(q0: np.ndarray, q1: np.ndarray, v_max: np.ndarray, a_max: np.ndarray,
                j_max: np.ndarray, *, v0: np.ndarray | None = None,
                v1: np.ndarray | None = None, a0: np.ndarray | None = None,
                a1: np.ndarray | None = None, max_knot_dt: float = 0.01,
                straight: bool = False) -> Move:
    """Time-optimal jerk-limited move from state (q0, v0, a0) to (q1, v1, a1).

    Knots: all phase switch times, refined so no knot interval exceeds ``max_knot_dt`` (the
    refinement is not needed for exactness, it keeps sampled views smooth). ``straight``:
    phase synchronisation (every joint on the same normalised profile), so a rest-to-rest
    move stays on the joint-space line q0 -> q1 (the line a free-move check verified).
    """
    dof = len(q0)
    z = np.zeros(dof)
    inp = InputParameter(dof)
    inp.current_position = np.asarray(q0, float).tolist()
    inp.current_velocity = (z if v0 is None else np.asarray(v0, float)).tolist()
    inp.current_acceleration = (z if a0 is None else np.asarray(a0, float)).tolist()
    inp.target_position = np.asarray(q1, float).tolist()
    inp.target_velocity = (z if v1 is None else np.asarray(v1, float)).tolist()
    inp.target_acceleration = (z if a1 is None else np.asarray(a1, float)).tolist()
    inp.max_velocity = np.asarray(v_max, float).tolist()
    inp.max_acceleration = np.asarray(a_max, float).tolist()
    inp.max_jerk = np.asarray(j_max, float).tolist()
    if straight:
        inp.synchronization = Synchronization.Phase
    traj = Trajectory(dof)
    try:
        res = Ruckig(dof).calculate(inp, traj)
    except Exception as e:  # ruckig raises RuntimeError on invalid input
        raise Infeasible(f"Ruckig could not compute the move: {e}",
                         details={"constraint": "ruckig", "value": None}) from e
    if res not in (Result.Working, Result.Finished):
        raise Infeasible(f"Ruckig could not compute the move: {res}",
                         details={"constraint": "ruckig", "value": str(res)})
    T = float(traj.duration)
    if T <= 0:
        st = np.asarray(q1, float)[None]
        return Move(np.zeros(1), st, np.zeros((1, dof)), np.zeros((1, dof)))

    switch = [0.0, T]
    for prof in traj.profiles[0]:  # one section (no intermediate waypoints)
        off = float(prof.brake.duration)
        switch.extend(np.cumsum(prof.brake.t).tolist())
        switch.extend((off + np.cumsum(prof.t)).tolist())
    ts = np.unique(np.clip(np.asarray(switch), 0.0, T))
    ts = ts[np.concatenate([[True], np.diff(ts) > 1e-9])]
    ts[-1] = T
    # refine long phases
    fine = [ts[:1]]
    for a, b in itertools.pairwise(ts):
        k = max(1, int(np.ceil((b - a) / max_knot_dt)))
        fine.append(np.linspace(a, b, k + 1)[1:])
    ts = np.concatenate(fine)
    q = np.empty((len(ts), dof))
    qd = np.empty_like(q)
    qdd = np.empty_like(q)
    for i, t in enumerate(ts):
        p, v, a = traj.at_time(float(t))
        q[i], qd[i], qdd[i] = p, v, a
    # exact boundary states
    q[0], q[-1] = q0, q1
    qd[0] = z if v0 is None else v0
    qd[-1] = z if v1 is None else v1
    qdd[0] = z if a0 is None else a0
    qdd[-1] = z if a1 is None else a1
    return Move(ts, q, qd, qdd)


def ruckig_polyline(knots: np.ndarray, v_max: np.ndarray, a_max: np.ndarray,
                    j_max: np.ndarray) -> Move:
    """Rest-to-rest straight Ruckig moves through the rows of ``knots`` (K >= 2), joined:
    the robot stops at every intermediate knot and moves on the joint-space line between
    consecutive knots (a planned free move's polyline, exactly)."""
    parts: list[Move] = []
    for a, b in itertools.pairwise(np.asarray(knots, float)):
        if np.max(np.abs(b - a)) <= 1e-12:
            continue
        parts.append(ruckig_move(a, b, v_max, a_max, j_max, straight=True))
    if not parts:
        z = np.zeros((1, knots.shape[1]))
        return Move(np.zeros(1), np.asarray(knots[-1:], float), z, z.copy())
    t_list, q_list, qd_list, qdd_list = [parts[0].t], [parts[0].q], [parts[0].qd], \
        [parts[0].qdd]
    off = parts[0].duration
    for mv in parts[1:]:
        t_list.append(mv.t[1:] + off)
        q_list.append(mv.q[1:])
        qd_list.append(mv.qd[1:])
        qdd_list.append(mv.qdd[1:])
        off += mv.duration
    return Move(np.concatenate(t_list), np.concatenate(q_list), np.concatenate(qd_list),
                np.concatenate(qdd_list))
