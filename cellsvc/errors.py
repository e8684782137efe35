"""One exception family for the whole product.

The API maps these to RFC 9457 problem+json responses; the queue maps them to a failed
job with a reason. ``InvalidInput`` is permanent (never retried), ``TransientError`` is
retried with backoff.
"""

from __future__ import annotations

from typing import Any


class CellsvcError(Exception):
    """Base class. ``field`` names the offending input (dotted path) where there is one."""

    http_status = 500
    retryable = False

    def __init__(self, message: str, *, field: str | None = None, details: Any = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
        self.details = details

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": type(self).__name__, "message": self.message}
        if self.field is not None:
            out["field"] = self.field
        if self.details is not None:
            out["details"] = self.details
        return out


class InvalidInput(CellsvcError):
    """The caller's input is wrong; retrying cannot help."""

    http_status = 422


class NotFound(CellsvcError):
    http_status = 404


class Conflict(CellsvcError):
    http_status = 409


class Infeasible(CellsvcError):
    """The input is well-formed but the task cannot be done (no IK, collision, limits...).

    ``details`` should say which pose, which constraint and the value.
    """

    http_status = 422


class TransientError(CellsvcError):
    """A temporary failure (database hiccup, lost lease); the queue retries it."""

    http_status = 503
    retryable = True


class QuotaExceeded(CellsvcError):
    """A per-workspace quota (queued jobs, children per job, artifact bytes) is used up.
    ``details`` names the quota, its limit and the current use."""

    http_status = 429
