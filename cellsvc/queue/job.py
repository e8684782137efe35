"""The job as the shell sees it: a ``JobState`` enum and an immutable ``Job`` value.

Only ``cellsvc.queue.core.Queue`` changes a job's state (see its transitions); everything
else reads ``Job`` values. ``Job.to_dict()`` is the JSON form the API returns.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TypedDict

from cellsvc.store.states import TERMINAL, TERMINAL_VALUES, JobState

__all__ = ["TERMINAL", "TERMINAL_VALUES", "Job", "JobState", "ResourcePin"]


class ResourcePin(TypedDict):
    """An exact resource version a job was submitted with."""

    kind: str
    id: str
    version: int


JsonObject = dict[str, object]


@dataclass(frozen=True, slots=True)
class Job:
    id: str
    workspace: str
    type: str
    state: JobState
    payload: JsonObject
    attempts: int
    max_attempts: int
    priority: int = 0
    resources: dict[str, ResourcePin] = field(default_factory=dict)
    timeout_s: float | None = None
    worker_id: str | None = None
    progress: float = 0.0
    progress_message: str = ""
    error: JsonObject | None = None
    result: JsonObject | None = None
    parent_id: str | None = None
    idempotency_key: str | None = None
    cancel_requested: bool = False
    created_at: float = 0.0
    started_at: float | None = None
    finished_at: float | None = None

    @classmethod
    def from_row(cls, row: Mapping[str, object]) -> Job:
        """From a ``jobs`` row (``RETURNING *`` mapping or column dict). Columns this value
        does not know (added by later migrations) are ignored."""
        d = dict(row)
        d["workspace"] = d.pop("workspace_id", d.get("workspace"))
        d["state"] = JobState(d["state"])
        d["resources"] = d.get("resources") or {}
        return cls(**{f.name: d[f.name] for f in _FIELDS if f.name in d})  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, object]:
        d = {f.name: getattr(self, f.name) for f in _FIELDS}
        d["state"] = self.state.value
        return d

    @property
    def terminal(self) -> bool:
        return self.state.terminal

    def __getitem__(self, key: str) -> object:
        """Read access by the JSON field name (``job["id"]``), for code written against
        the dict form; new code uses the attributes."""
        if key not in _NAMES:
            raise KeyError(key)
        v = getattr(self, key)
        return v.value if isinstance(v, JobState) else v

    def get(self, key: str, default: object = None) -> object:
        return self[key] if key in _NAMES else default


_FIELDS = dataclasses.fields(Job)
_NAMES = frozenset(f.name for f in _FIELDS)
