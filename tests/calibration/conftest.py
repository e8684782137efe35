# The service fixtures (migrated SQLite / per-worker PostgreSQL databases) of tests/service.
from tests.service.conftest import (  # noqa: F401
    db_url,
    pg_server,
    pg_url,
    sqlite_template,
    sqlite_url,
)
