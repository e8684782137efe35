"""Job states: the values of ``jobs.state``. Every other module uses these names."""

from __future__ import annotations

from enum import StrEnum


class JobState(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def terminal(self) -> bool:
        return self in TERMINAL


TERMINAL: frozenset[JobState] = frozenset(
    {JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED})
# Plain strings for SQL `IN (...)` and query-parameter patterns.
STATE_VALUES: tuple[str, ...] = tuple(s.value for s in JobState)
TERMINAL_VALUES: tuple[str, ...] = tuple(s.value for s in JobState if s in TERMINAL)
