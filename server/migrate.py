"""Alembic driven from code, so migrations work from an installed package (``phri db ...``).

The configuration is ``migrations/alembic.ini`` inside the installed ``migrations`` package; the
database URL is handed over in ``Config.attributes`` (never written into the ini, where ``%`` in a
password would be taken for interpolation).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, pool

from server.db import make_engine


def migrations_dir() -> Path:
    import migrations

    return Path(migrations.__file__).resolve().parent


def alembic_config(database_url: str | None = None, *, connection: Connection | None = None) -> Config:
    cfg = Config(str(migrations_dir() / "alembic.ini"))
    cfg.set_main_option("script_location", str(migrations_dir()))
    if database_url:
        cfg.attributes["database_url"] = database_url
    if connection is not None:
        cfg.attributes["connection"] = connection
    return cfg


@contextmanager
def _migration_connection(database_url: str) -> Iterator[Connection]:
    # Foreign keys OFF on SQLite while migrating (see migrations/env.py); a single connection.
    engine = make_engine(database_url, sqlite_foreign_keys=False, poolclass=pool.NullPool)
    try:
        with engine.execution_options(sqlite_begin="IMMEDIATE").connect() as conn:
            yield conn
    finally:
        engine.dispose()


def upgrade(database_url: str, revision: str = "head") -> None:
    """Apply migrations up to ``revision`` (default: the newest)."""
    with _migration_connection(database_url) as conn:
        command.upgrade(alembic_config(database_url, connection=conn), revision)


def downgrade(database_url: str, revision: str) -> None:
    """Revert migrations down to ``revision`` (``base``: an empty database)."""
    with _migration_connection(database_url) as conn:
        command.downgrade(alembic_config(database_url, connection=conn), revision)


def head_revision() -> str | None:
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def current_revision(database_url: str) -> str | None:
    engine = make_engine(database_url, poolclass=pool.NullPool)
    try:
        with engine.connect() as conn:
            return MigrationContext.configure(conn).get_current_revision()
    finally:
        engine.dispose()


def schema_diff(database_url: str) -> list[Any]:
    """What autogenerate would change to make the database match the models ([] when they agree)."""
    from alembic.autogenerate import compare_metadata

    from server.models import Base

    engine = make_engine(database_url, poolclass=pool.NullPool)
    try:
        with engine.connect() as conn:
            ctx = MigrationContext.configure(conn, opts={"compare_type": True, "render_as_batch": True})
            return list(compare_metadata(ctx, Base.metadata))
    finally:
        engine.dispose()


def revision(
    database_url: str, message: str, *, autogenerate: bool = True, rev_id: str | None = None
) -> None:
    """Write a new migration script (developers: run against a database at head)."""
    with _migration_connection(database_url) as conn:
        command.revision(
            alembic_config(database_url, connection=conn),
            message=message,
            autogenerate=autogenerate,
            rev_id=rev_id,
        )
