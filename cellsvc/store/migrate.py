"""Alembic glue: locate the migration scripts, upgrade, and refuse to run un-migrated.

The scripts live in the top-level ``migrations/`` directory of the source tree (next to the
``cellsvc`` package; an editable install finds them there); the wheel ships a copy as
package data ``cellsvc/_migrations`` (setup.py's build hook). ``CELLSVC_MIGRATIONS_DIR``
overrides the location for other layouts.
"""

from __future__ import annotations

import logging
import os
from functools import lru_cache
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine

from cellsvc.errors import CellsvcError


class NotMigrated(CellsvcError):
    """The database schema is missing or older than this code."""


PACKAGED = Path(__file__).resolve().parents[1] / "_migrations"  # in an installed wheel
SOURCE_TREE = Path(__file__).resolve().parents[2] / "migrations"  # checkout / editable


def migrations_dir() -> Path:
    """``CELLSVC_MIGRATIONS_DIR`` if set, else the copy shipped in the wheel
    (``cellsvc/_migrations``), else ``migrations/`` of the source tree."""
    env = os.environ.get("CELLSVC_MIGRATIONS_DIR")
    candidates = [Path(env)] if env else [PACKAGED, SOURCE_TREE]
    for d in candidates:
        if (d / "env.py").is_file():
            return d
    raise CellsvcError(
        f"Alembic scripts not found in {' or '.join(map(str, candidates))}; set "
        "CELLSVC_MIGRATIONS_DIR to the migrations/ dir"
    )


def alembic_config(url: str) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    # '%' must be escaped for ConfigParser interpolation.
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(url: str, revision: str = "head") -> None:
    command.upgrade(alembic_config(url), revision)


@lru_cache(maxsize=1)
def head_revision() -> str | None:
    return ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()


def current_revision(engine: Engine) -> str | None:
    # MigrationContext logs two INFO lines per call ("Context impl ...", "Will assume ...");
    # /healthz calls this on every probe, so keep them out of the log here.
    lg = logging.getLogger("alembic.runtime.migration")
    level = lg.level
    lg.setLevel(logging.WARNING)
    try:
        with engine.connect() as conn:
            rev = MigrationContext.configure(conn).get_current_revision()
            conn.rollback()
            return rev
    finally:
        lg.setLevel(level)


def ensure_migrated(engine: Engine) -> None:
    """Raise NotMigrated with the fixing command unless the database is at head."""
    head = head_revision()
    cur = current_revision(engine)
    if cur != head:
        url = engine.url.render_as_string(hide_password=True)
        raise NotMigrated(
            f"database {url} is at revision {cur or '(empty)'}, code needs {head}: "
            f"run `cellsvc db upgrade --db '{url}'` (or set CELLSVC_DATABASE_URL)"
        )
