"""FastAPI application factory. Routers are thin: they validate, call store/queue, return."""

from __future__ import annotations

from fastapi import FastAPI
from sqlalchemy import Engine

from cellsvc import __version__
from cellsvc.api import audit, jobs, ops, problems, resources
from cellsvc.api.deps import TokenCache
from cellsvc.api.limits import BodyLimitMiddleware
from cellsvc.queue.core import Queue
from cellsvc.queue.registry import load_handlers
from cellsvc.settings import Settings, get_settings
from cellsvc.store.migrate import ensure_migrated


def create_app(
    settings: Settings | None = None, *, engine: Engine | None = None,
    check_migrations: bool = True,
) -> FastAPI:
    """Build the app. Raises ``NotMigrated`` (naming the command that fixes it) when the
    database schema is not at the head revision."""
    settings = settings or get_settings()
    queue = Queue(settings, engine)
    if check_migrations:
        ensure_migrated(queue.engine)
    # The API validates job types against the registry, so it loads the same handlers.
    load_handlers(settings.handler_modules, app=settings.load_app_handlers)
    app = FastAPI(
        title="cellsvc",
        version=__version__,
        description="Robot-program export and cell-commissioning service.",
        openapi_url="/v1/openapi.json",
        docs_url="/v1/docs",
        redoc_url=None,
    )
    app.state.queue = queue
    app.state.settings = settings
    app.state.token_cache = TokenCache()
    problems.install(app)
    app.include_router(ops.router)
    app.include_router(resources.router)
    app.include_router(jobs.router)
    app.include_router(audit.router)
    app.add_middleware(BodyLimitMiddleware, max_body=settings.max_body_bytes,  # type: ignore[arg-type]
                       max_upload=settings.max_upload_bytes)
    return app
