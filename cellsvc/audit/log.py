"""Who did what: the append-only audit event log (``audit_events``).

Every state change through the API calls :func:`record` in the same transaction as the
change, so an event exists exactly when the change was committed. Token code calls it too:
``record(s, ws, actor_token_id, "token.create" | "token.revoke", token_id)``.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from cellsvc.errors import InvalidInput
from cellsvc.store.db import now
from cellsvc.store.models import ApiToken, AuditEvent
from cellsvc.store.repo import decode_cursor, encode_cursor

# actions recorded (documentation; anything "<kind>.<verb>" is accepted)
ACTIONS = (
    "robot|tool|workpiece|cell|path|process .create/.update/.delete",
    "job.submit", "job.cancel", "job.retry", "job.rerun", "token.create", "token.revoke",
)


def record(s: Session, workspace_id: str, token_id: str | None, action: str, subject: str,
           details: dict[str, Any] | None = None) -> None:
    s.add(AuditEvent(workspace_id=workspace_id, token_id=token_id, action=action[:64],
                     subject=subject[:128], at=now(), details=details))


def token_names(s: Session, workspace_id: str, ids: set[str]) -> dict[str, str | None]:
    if not ids:
        return {}
    rows = s.execute(select(ApiToken.id, ApiToken.name).where(
        ApiToken.workspace_id == workspace_id, ApiToken.id.in_(sorted(ids)))).all()
    return {i: n for i, n in rows}


def list_events(
    s: Session, workspace_id: str, *, action: str | None = None, subject: str | None = None,
    token_id: str | None = None, since: float | None = None, until: float | None = None,
    limit: int = 100, cursor: str | None = None,
) -> tuple[list[dict[str, Any]], str | None]:
    """Events of a workspace, newest first, keyset-paginated on (at, id)."""
    stmt = select(AuditEvent).where(AuditEvent.workspace_id == workspace_id)
    if action:
        # "job" matches every job.* action; "job.submit" only that one
        stmt = stmt.where(AuditEvent.action == action if "." in action
                          else AuditEvent.action.startswith(action + "."))
    if subject:
        stmt = stmt.where(AuditEvent.subject.startswith(subject))
    if token_id:
        stmt = stmt.where(AuditEvent.token_id == token_id)
    if since is not None:
        stmt = stmt.where(AuditEvent.at >= since)
    if until is not None:
        stmt = stmt.where(AuditEvent.at < until)
    if cursor:
        ts, id_ = decode_cursor(cursor)
        if not id_.isdigit():
            raise InvalidInput("malformed cursor", field="cursor")
        stmt = stmt.where((AuditEvent.at < ts)
                          | ((AuditEvent.at == ts) & (AuditEvent.id < int(id_))))
    rows = s.scalars(stmt.order_by(AuditEvent.at.desc(), AuditEvent.id.desc())
                     .limit(limit + 1)).all()
    names = token_names(s, workspace_id, {e.token_id for e in rows if e.token_id})
    items = [{"id": e.id, "at": e.at, "action": e.action, "subject": e.subject,
              "token_id": e.token_id, "token_name": names.get(e.token_id or ""),
              "details": e.details} for e in rows[:limit]]
    nxt = encode_cursor(rows[limit - 1].at, str(rows[limit - 1].id)) if len(rows) > limit \
        else None
    return items, nxt
