"""One result type for every planner (fast, graph, optimal).

Plain dataclasses over numpy arrays: the planning core returns them, the service stores
``to_dict()``; nothing here touches a database.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class PlanFailure:
    """Why a plan failed, precisely enough for a robot programmer to act on.

    ``reason`` is one of: "no_ik" (pose unreachable), "joint_limit", "reach", "collision",
    "continuity" (a transition breaks q_dist), "tolerance" (a constraint cannot be held),
    "singularity", "solver".
    """

    pose_index: int | None
    reason: str
    message: str
    constraint: str | None = None
    value: float | None = None
    details: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "pose_index": self.pose_index,
            "reason": self.reason,
            "message": self.message,
            "constraint": self.constraint,
            "value": self.value,
            "details": self.details,
        }


@dataclass
class PlanResult:
    """Output of ``cellsvc.planning.plan``.

    q: (N, dof) joint path in model joint values (rad), one row per path pose.
    alternatives: other complete continuous joint paths found (each (N, dof)).
    deviations: (N, 6) used deviation of T w.r.t. M: position (m) in M, then RPY (rad).
    clearance: (N, n_obstacles) minimum distance per obstacle (m); empty if none checked.
    starts: one dict per start configuration: {"q0", "reached" (poses), "ok", "cost"}.
    report: planner-specific figures (timings, counts, joint margins, singularity measures).
    external: (N, m) external axis values per pose (m / rad) when the cell has external axes
        planned or scheduled (issue 26), else None.
    """

    ok: bool
    planner: str
    q: np.ndarray
    alternatives: list[np.ndarray] = field(default_factory=list)
    deviations: np.ndarray | None = None
    clearance: np.ndarray | None = None
    obstacle_names: list[str] = field(default_factory=list)
    starts: list[dict[str, Any]] = field(default_factory=list)
    report: dict[str, Any] = field(default_factory=dict)
    failure: PlanFailure | None = None
    # External axis values per pose (N, m), SI (issue 26); None: no external axes moved.
    external: np.ndarray | None = None
    # The plan contract (cellsvc.planning.verified): the path as planned when the check
    # between the poses densified it (q has its rows; None: the input path), and the
    # check's figures for reports. Not part of to_dict (the plan JSON is unchanged).
    path: Any = None
    verification: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        def arr(a: np.ndarray | None) -> Any:
            return None if a is None else np.asarray(a).tolist()

        return {
            "ok": self.ok,
            "planner": self.planner,
            "q": arr(self.q),
            "alternatives": [arr(a) for a in self.alternatives],
            "deviations": arr(self.deviations),
            "clearance": arr(self.clearance),
            "obstacle_names": self.obstacle_names,
            "starts": [
                {k: (arr(v) if isinstance(v, np.ndarray) else v) for k, v in s.items()}
                for s in self.starts
            ],
            "report": self.report,
            "failure": None if self.failure is None else self.failure.to_dict(),
            # only with external axes: the plan JSON of other cells is unchanged
            **({"external": arr(self.external)} if self.external is not None else {}),
        }
