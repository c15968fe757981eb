"""The console database: SQLAlchemy 2 engine + Alembic migrations, configured in code.

:func:`open_database` connects (SQLite by default, any SQLAlchemy URL works, e.g.
``postgresql+psycopg://…``), runs ``alembic upgrade head`` from the migrations shipped
inside this package (no ``alembic.ini`` needed) and returns a :class:`Database`.

Durability: on SQLite every connection uses ``journal_mode=WAL`` and
``synchronous=FULL`` (a committed transaction is fsynced before ``commit()`` returns)
and enforces foreign keys. Callers that acknowledge something to a user commit first.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, inspect
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from core.errors import UserError

log = logging.getLogger(__name__)

MIGRATIONS_DIR = Path(__file__).with_name("migrations")


def sqlite_url(path: str | Path) -> str:
    """The SQLAlchemy URL of an SQLite file."""
    return f"sqlite:///{Path(path)}"


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=FULL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA busy_timeout=10000")
    cur.close()


def make_engine(url: str) -> Engine:
    """An engine for ``url`` with the durability settings above."""
    try:
        parsed = make_url(url)
    except Exception as e:
        msg = f"database URL {url!r} is not valid: {e}; use e.g. sqlite:///study.db"
        raise UserError(msg) from e
    if parsed.get_backend_name() == "sqlite":
        db = parsed.database
        if db and db != ":memory:":
            parent = Path(db).expanduser().resolve().parent
            if not parent.is_dir():
                raise UserError(f"folder {parent} for the database does not exist; create it")
        engine = create_engine(url, connect_args={"check_same_thread": False})
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    return create_engine(url, pool_pre_ping=True)


def alembic_config(url: str, engine: Engine | None = None, *, output: Any = None) -> Any:
    """An Alembic ``Config`` pointing at the packaged migrations (``output``: where
    offline ``--sql`` mode writes its script)."""
    from alembic.config import Config

    cfg = Config(output_buffer=output) if output is not None else Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    if engine is not None:
        cfg.attributes["engine"] = engine
    return cfg


def upgrade(engine: Engine, url: str, revision: str = "head") -> None:
    """Apply migrations up to ``revision`` on ``engine``."""
    alembic_log = logging.getLogger("alembic")
    if alembic_log.level == logging.NOTSET:  # its per-step INFO lines say nothing useful
        alembic_log.setLevel(logging.WARNING)
    from alembic import command

    with engine.begin() as conn:
        cfg = alembic_config(url)
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)


def current_revision(engine: Engine) -> str | None:
    """The Alembic revision the database is at (None: not migrated)."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        rev: str | None = MigrationContext.configure(conn).get_current_revision()
        return rev


def head_revision() -> str:
    """The newest revision shipped in ``server/db/migrations/versions``."""
    from alembic.script import ScriptDirectory

    script = ScriptDirectory.from_config(alembic_config("sqlite://"))
    head = script.get_current_head()
    assert head is not None
    return head


@dataclass
class Database:
    """An open, migrated database."""

    url: str
    engine: Engine
    sessionmaker: sessionmaker[Session]

    @contextlib.contextmanager
    def session(self) -> Iterator[Session]:
        """A session committed on success, rolled back on error."""
        with self.sessionmaker() as s, s.begin():
            yield s

    def tables(self) -> list[str]:
        return sorted(inspect(self.engine).get_table_names())

    def close(self) -> None:
        self.engine.dispose()


def open_database(url: str, *, migrate: bool = True) -> Database:
    """Connect to ``url`` and (by default) bring its schema to the newest revision."""
    engine = make_engine(url)
    if migrate:
        try:
            upgrade(engine, url)
        except UserError:
            raise
        except Exception as e:
            engine.dispose()
            raise UserError(f"could not open or migrate the database {url!r}: {e}") from e
    log.debug("database %s at revision %s", url, current_revision(engine))
    return Database(url, engine, sessionmaker(engine, expire_on_commit=False))
