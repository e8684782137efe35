"""Request-scoped dependencies: database session and the authenticated principal."""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from fastapi import Depends, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session
from starlette.exceptions import HTTPException

from cellsvc.queue.core import Queue
from cellsvc.store import repo

# Each scope implies the ones before it.
SCOPE_ORDER = {"read": 0, "submit": 1, "admin": 2}


@dataclass(frozen=True)
class Principal:
    token_id: str
    workspace: str
    scopes: tuple[str, ...]

    def has(self, scope: str) -> bool:
        need = SCOPE_ORDER[scope]
        return any(SCOPE_ORDER.get(s, -1) >= need for s in self.scopes)


def get_queue(request: Request) -> Queue:
    return request.app.state.queue  # type: ignore[no-any-return]


def get_session(request: Request) -> Iterator[Session]:
    q: Queue = request.app.state.queue
    # GET/HEAD never write: a read transaction (on SQLite it does not take the write lock).
    ctx = q.read_session() if request.method in ("GET", "HEAD") else q.session()
    with ctx as s:
        yield s


# A revoked or expired token keeps working for at most this long in OTHER API processes
# (the process that revokes clears its own cache at once). Bound stated in README.
TOKEN_CACHE_S = 1.0


class TokenCache:
    """sha256(token) → (expiry, Principal | None): saves a query and a thread hop per
    request. Bounded; entries expire after TOKEN_CACHE_S.

    Versioned: a look-up notes ``generation`` before it reads the database and ``put``
    drops its answer if the cache was invalidated meanwhile. The revoking request
    invalidates AFTER its commit, so no look-up that read the token as still valid can
    cache it once the revoke has answered."""

    def __init__(self, max_entries: int = 10_000, ttl_s: float = TOKEN_CACHE_S) -> None:
        self._d: dict[str, tuple[float, Principal | None]] = {}
        self._max = max_entries
        self._ttl = ttl_s
        self.generation = 0

    def get(self, key: str) -> tuple[bool, Principal | None]:
        hit = self._d.get(key)
        if hit is None or hit[0] < time.monotonic():
            return False, None
        return True, hit[1]

    def put(self, key: str, p: Principal | None, generation: int | None = None) -> None:
        if generation is not None and generation != self.generation:
            return  # read before an invalidation: may be stale
        if len(self._d) >= self._max:
            self._d.clear()
        self._d[key] = (time.monotonic() + self._ttl, p)

    def clear(self) -> None:
        """Invalidate: every entry, and every look-up still in flight."""
        self.generation += 1
        self._d.clear()


def _lookup(q: Queue, token: str) -> Principal | None:
    with q.read_session() as s:
        t = repo.lookup_token(s, token)
    return None if t is None else Principal(t["id"], t["workspace"], tuple(t["scopes"]))


UNAUTHORIZED = {"WWW-Authenticate": 'Bearer realm="cellsvc"'}
INVALID_TOKEN = {"WWW-Authenticate": 'Bearer error="invalid_token"'}


def bearer_token(authorization: str | None) -> str | None:
    scheme, _, token = (authorization or "").partition(" ")
    token = token.strip()
    return token if scheme.lower() == "bearer" and token else None


async def resolve_token(app_state: Any, token: str) -> Principal | None:
    """The principal of a bearer token (cached ≤ TOKEN_CACHE_S), None if unknown, revoked or
    expired. Database errors propagate (the caller answers 503)."""
    cache: TokenCache = app_state.token_cache
    key = hashlib.sha256(token.encode()).hexdigest()
    found, p = cache.get(key)
    if not found:
        gen = cache.generation
        p = await run_in_threadpool(_lookup, app_state.queue, token)
        cache.put(key, p, gen)
    return p


# Declares the bearer scheme in the OpenAPI document; auto_error=False: our own 401 problem.
bearer_scheme = HTTPBearer(auto_error=False, description="API token: `Bearer csv_...`")


async def _principal(request: Request,
                     creds: HTTPAuthorizationCredentials | None = Depends(bearer_scheme)
                     ) -> Principal:
    # The auth gate (cellsvc.api.edge) already resolved it for requests with a body.
    pre = request.scope.get("state", {}).get("principal")
    if isinstance(pre, Principal):
        return pre
    token = bearer_token(request.headers.get("authorization"))
    if token is None:
        raise HTTPException(401, "missing bearer token", headers=UNAUTHORIZED)
    p = await resolve_token(request.app.state, token)
    if p is None:
        raise HTTPException(401, "invalid, expired or revoked token", headers=INVALID_TOKEN)
    return p


def require(scope: str) -> Callable[..., Any]:
    # async: no I/O here, so no thread-pool hop for it.
    async def dep(p: Principal = Depends(_principal)) -> Principal:
        if not p.has(scope):
            raise HTTPException(403, f"token lacks the '{scope}' scope")
        return p

    dep.required_scope = scope  # type: ignore[attr-defined]  # read by the auth gate
    return dep


# scope="function": the transaction commits before the response is sent, so a client that
# got 201 can read what it created from any other connection at once.
SESSION: Any = Depends(get_session, scope="function")
