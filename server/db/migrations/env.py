"""Alembic environment, configured from ``server.db.engine`` (no alembic.ini needed).

``server.db.engine.upgrade`` hands a live connection in ``config.attributes["connection"]``;
otherwise (the ``alembic`` command line with ``-x``-less use) the URL of the config is
used.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import Connection, create_engine

from server.db.tables import Base
from server.study import models as _study_models  # noqa: F401  (registers the tables)

config = context.config
target_metadata = Base.metadata


def _run(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        render_as_batch=connection.dialect.name == "sqlite",
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    conn = config.attributes.get("connection")
    if conn is not None:
        _run(conn)
        return
    engine = create_engine(config.get_main_option("sqlalchemy.url") or "sqlite://")
    with engine.begin() as c:
        _run(c)
    engine.dispose()


def run_migrations_offline() -> None:
    context.configure(
        url=config.get_main_option("sqlalchemy.url"),
        target_metadata=target_metadata,
        literal_binds=True,
    )
    with context.begin_transaction():
        context.run_migrations()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
