"""Service configuration from environment variables (prefix ``CELLSVC_``); CLI flags override.

Only the shell (store, queue, API, CLI) reads settings; the planning core never does.
"""

from __future__ import annotations

from functools import lru_cache

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CELLSVC_", extra="ignore")

    database_url: str = Field(
        default="sqlite:///./cellsvc.db",
        description="SQLAlchemy URL; PostgreSQL: postgresql+psycopg://user@host:5432/db",
    )
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    api_workers: int = Field(default=1, ge=1, le=64, description="API processes (serve)")
    max_body_bytes: int = Field(default=10_000_000, gt=0, description="JSON request bodies")
    max_upload_bytes: int = Field(default=100_000_000, gt=0, description="mesh uploads")
    # Uploads over this size are parsed in a child process under an address-space cap
    # (cellsvc.api.uploads): the API process never holds a parsed mesh.
    upload_inprocess_bytes: int = Field(default=2_000_000, ge=0, description="uploads up to "
                                        "this size are checked in the API process")
    upload_check_memory_mb: int = Field(default=1536, ge=256, description="address-space "
                                        "cap of the mesh-check child process, MiB")
    upload_check_timeout_s: float = Field(default=300.0, gt=0)
    # /metrics: scraped with this bearer token (unset: /metrics answers 401 to everyone);
    # the database is queried at most once per metrics_cache_s per API process.
    metrics_token: str | None = Field(default=None, min_length=16, repr=False)
    metrics_cache_s: float = Field(default=10.0, ge=0)
    # Touched by each worker's loop and by the lease heartbeat of a running job: the
    # liveness probe (`cellsvc alive --file`) sees a worker that stopped making progress.
    worker_alive_file: str | None = None
    lease_seconds: float = Field(default=30.0, gt=0, description="job lease; renewed by heartbeat")
    worker_concurrency: int = Field(default=1, ge=1, le=256)
    poll_interval_s: float = Field(default=0.5, gt=0, description="idle poll of the queue")
    backoff_base_s: float = Field(default=2.0, ge=0, description="retry delay base (2^n growth)")
    backoff_max_s: float = Field(default=300.0, ge=0)
    drain_timeout_s: float = Field(
        default=60.0, ge=0, description="after SIGTERM, time to finish a job before releasing it"
    )
    # Extra handler modules imported by workers, besides the built-ins and cellsvc.jobs.
    handler_modules: list[str] = Field(default_factory=list)
    # When False, workers do not import cellsvc.jobs (queue tests/benchmarks only).
    load_app_handlers: bool = True
    log_level: str = "INFO"

    # ---- queue and store (bounds, quotas, outages, retention)
    max_job_attempts: int = Field(default=10, ge=1, le=100,
                                  description="upper bound of a job's max_attempts")
    max_planner_workers: int = Field(default=4, ge=1, le=64,
                                     description="upper bound of planner_options.workers")
    quota_queued_jobs: int = Field(default=10_000, ge=1,
                                   description="per workspace: queued top-level jobs")
    quota_running_jobs: int = Field(default=32, ge=1,
                                    description="per workspace: jobs running at once")
    quota_children_per_job: int = Field(default=5000, ge=0,
                                        description="child jobs one job may spawn")
    quota_artifact_bytes: int = Field(default=20_000_000_000, ge=0,
                                      description="per workspace: stored artifact bytes")
    db_retry_s: float = Field(default=20.0, ge=0, description="retry a statement this long "
                              "when the database connection is lost")
    retention_days: float | None = Field(default=None, gt=0, description="purge finished "
                                         "jobs and their artifacts after this many days")


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()
