"""Alembic environment: migrates the connection :mod:`server.migrate` hands over, or the configured URL.

* ``render_as_batch=True``: SQLite cannot ALTER most things, so batch mode rebuilds the table
  ("move and copy"); on PostgreSQL the batch directives are plain ALTERs.
* SQLite: foreign keys are turned OFF (outside any transaction, where the PRAGMA has effect)
  before migrating — with them ON, rebuilding a parent table cascade-deletes its children — and
  ``PRAGMA foreign_key_check`` must come back empty afterwards. The whole upgrade runs in one
  transaction (our engine emits BEGIN itself, so SQLite's DDL is transactional) and is committed
  explicitly, so the version stamp is never rolled back and a failed step leaves nothing behind.
* PostgreSQL: an advisory lock serialises app instances that start at the same time.
* Columns of our TypeDecorators are rendered as their plain SQL types, so migration scripts do
  not import application code that may change after them.
"""

from __future__ import annotations

from typing import Any

from alembic import context
from sqlalchemy import pool
from sqlalchemy.engine import Connection
from sqlalchemy.types import TypeDecorator

from server.db import make_engine
from server.models import Base

config = context.config
target_metadata = Base.metadata

# Any constant: the key of the PostgreSQL advisory lock held while migrating.
PG_MIGRATION_LOCK = 0x70485249


def render_item(type_: str, obj: Any, autogen_context: Any) -> str | bool:
    if type_ == "type" and isinstance(obj, TypeDecorator):
        return f"sa.{obj.impl_instance!r}"
    return False


def _database_url() -> str:
    url = config.attributes.get("database_url") or config.get_main_option("sqlalchemy.url")
    if url:
        return url
    from server.config import Settings

    return Settings().resolved_database_url()


def _configure(connection: Connection | None = None, url: str | None = None) -> None:
    context.configure(
        connection=connection,
        url=url,
        target_metadata=target_metadata,
        render_as_batch=True,
        compare_type=True,
        render_item=render_item,
        transactional_ddl=True,
        literal_binds=connection is None,
    )


def run_migrations_offline() -> None:
    _configure(url=_database_url())
    with context.begin_transaction():
        context.run_migrations()


def _run(connection: Connection) -> None:
    sqlite = connection.dialect.name == "sqlite"
    restore_fk = False
    if sqlite:
        if connection.in_transaction():
            connection.commit()
        raw = connection.connection.driver_connection
        restore_fk = bool(raw.execute("PRAGMA foreign_keys").fetchone()[0])
        raw.execute("PRAGMA foreign_keys=OFF")
    try:
        _configure(connection=connection)
        with context.begin_transaction():
            if connection.dialect.name == "postgresql":
                connection.exec_driver_sql(f"SELECT pg_advisory_xact_lock({PG_MIGRATION_LOCK})")
            context.run_migrations()
            if sqlite:
                broken = connection.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
                if broken:
                    raise RuntimeError(f"migration left rows violating foreign keys: {broken[:5]}")
        if connection.in_transaction():
            connection.commit()
    finally:
        if sqlite and restore_fk:
            if connection.in_transaction():
                connection.rollback()
            connection.connection.driver_connection.execute("PRAGMA foreign_keys=ON")


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    engine = make_engine(_database_url(), sqlite_foreign_keys=False, poolclass=pool.NullPool)
    try:
        with engine.connect() as conn:
            _run(conn)
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
