"""Token administration: list and revoke (creation and lookup are in ``repo``).

Revocation is a row update; API processes cache lookups for at most
``cellsvc.api.deps.TOKEN_CACHE_S`` (1 s), so a revoked token stops working everywhere within
that bound, and at once in the process that revoked it.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from cellsvc.errors import NotFound
from cellsvc.store.db import now
from cellsvc.store.models import ApiToken


def token_dict(t: ApiToken) -> dict[str, Any]:
    n = now()
    state = ("revoked" if t.revoked else
             "expired" if t.expires_at is not None and t.expires_at <= n else "active")
    return {"id": t.id, "workspace": t.workspace_id, "name": t.name, "scopes": t.scopes.split(),
            "created_at": t.created_at, "expires_at": t.expires_at, "revoked_at": t.revoked_at,
            "state": state}


def list_tokens(s: Session, workspace_id: str | None = None, *, include_revoked: bool = True
                ) -> list[dict[str, Any]]:
    """Tokens (never their secrets) of one workspace, or of all when ``workspace_id`` is
    None (the CLI, run by the operator)."""
    q = select(ApiToken).order_by(ApiToken.created_at, ApiToken.id)
    if workspace_id is not None:
        q = q.where(ApiToken.workspace_id == workspace_id)
    if not include_revoked:
        q = q.where(ApiToken.revoked.is_(False))
    return [token_dict(t) for t in s.scalars(q)]


def revoke_token(s: Session, token_id: str, workspace_id: str | None = None) -> dict[str, Any]:
    """Revoke by id (idempotent). With ``workspace_id``, another workspace's token is 404."""
    t = s.get(ApiToken, token_id, with_for_update=True)
    if t is None or (workspace_id is not None and t.workspace_id != workspace_id):
        raise NotFound(f"token {token_id} not found", field="token_id")
    if not t.revoked:
        t.revoked = True
        t.revoked_at = now()
        s.flush()
    return token_dict(t)
