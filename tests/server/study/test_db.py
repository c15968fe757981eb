"""The database opens, migrates a fresh file to head, and the schema matches the ORM."""

from __future__ import annotations

from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import select, text

from core.errors import UserError
from server.db.engine import current_revision, head_revision, open_database, sqlite_url
from server.db.tables import AuditEntry, Base, User


def test_fresh_database_upgrades_to_head(tmp_path: Path) -> None:
    db = open_database(sqlite_url(tmp_path / "a.db"))
    try:
        assert current_revision(db.engine) == head_revision()
        assert {"users", "audit_log", "participants", "study_sessions", "session_events"} <= set(
            db.tables()
        )
        with db.engine.connect() as c:
            assert c.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert c.execute(text("PRAGMA synchronous")).scalar() == 2  # FULL
            diff = compare_metadata(MigrationContext.configure(c), Base.metadata)
        assert diff == [], f"migrations and ORM disagree: {diff}"
    finally:
        db.close()


def test_reopen_is_idempotent_and_keeps_rows(tmp_path: Path) -> None:
    url = sqlite_url(tmp_path / "b.db")
    db = open_database(url)
    with db.session() as s:
        s.add(User(username="ada", password_hash="x", role="admin"))
        s.add(AuditEntry(username="ada", action="login", detail={"ip": "127.0.0.1"}))
    db.close()
    db = open_database(url)
    try:
        with db.session() as s:
            assert s.scalars(select(User.username)).all() == ["ada"]
            entry = s.scalars(select(AuditEntry)).one()
            assert entry.detail == {"ip": "127.0.0.1"}
            assert entry.t is not None
    finally:
        db.close()


def test_role_is_checked(tmp_path: Path) -> None:
    db = open_database(sqlite_url(tmp_path / "c.db"))
    try:
        with pytest.raises(Exception, match="CHECK"), db.session() as s:
            s.add(User(username="bob", password_hash="x", role="superuser"))
    finally:
        db.close()


def test_missing_folder_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="does not exist"):
        open_database(sqlite_url(tmp_path / "nope" / "x.db"))


def test_migrations_render_for_postgresql() -> None:
    """Offline mode renders the whole chain for PostgreSQL: nothing SQLite-only."""
    import io

    from alembic import command

    from server.db.engine import alembic_config

    buf = io.StringIO()
    command.upgrade(alembic_config("postgresql://u@localhost/db", output=buf), "head", sql=True)
    sql = buf.getvalue()
    for table in ("users", "audit_log", "participants", "study_sessions", "session_events"):
        assert f"CREATE TABLE {table}" in sql
    assert "TIMESTAMP WITH TIME ZONE" in sql and "PRAGMA" not in sql


# -- the same on a real PostgreSQL server (tests/server/study/pgserver.py) ------------------


def test_postgresql_fresh_database_upgrades_to_head_and_matches_the_orm(pg_url: str) -> None:
    db = open_database(pg_url)
    try:
        assert db.engine.dialect.name == "postgresql"
        assert current_revision(db.engine) == head_revision()
        assert {"users", "audit_log", "participants", "study_sessions", "session_events"} <= set(
            db.tables()
        )
        with db.engine.connect() as c:
            assert c.execute(text("SHOW synchronous_commit")).scalar() == "on"
            diff = compare_metadata(MigrationContext.configure(c), Base.metadata)
        assert diff == [], f"migrations and ORM disagree on PostgreSQL: {diff}"
    finally:
        db.close()


def test_postgresql_reopen_keeps_rows_and_checks_roles(pg_url: str) -> None:
    db = open_database(pg_url)
    with db.session() as s:
        s.add(User(username="ada", password_hash="x", role="admin"))
        s.add(AuditEntry(username="ada", action="login", detail={"ip": "127.0.0.1"}))
    db.close()
    db = open_database(pg_url)  # a second upgrade to head is a no-op
    try:
        with db.session() as s:
            assert s.scalars(select(User.username)).all() == ["ada"]
            entry = s.scalars(select(AuditEntry)).one()
            assert entry.detail == {"ip": "127.0.0.1"}
            assert entry.t.tzinfo is not None
        with pytest.raises(Exception, match="ck_users_role"), db.session() as s:
            s.add(User(username="bob", password_hash="x", role="superuser"))
    finally:
        db.close()


def test_postgresql_downgrade_to_base_and_upgrade_again(pg_url: str) -> None:
    from alembic import command

    from server.db.engine import alembic_config

    db = open_database(pg_url)
    try:
        with db.engine.begin() as conn:
            cfg = alembic_config(pg_url)
            cfg.attributes["connection"] = conn
            command.downgrade(cfg, "base")
        assert db.tables() == ["alembic_version"]
    finally:
        db.close()
    db = open_database(pg_url)
    try:
        assert current_revision(db.engine) == head_revision()
    finally:
        db.close()


def test_postgresql_unreachable_server_is_a_user_error(pg_server: object) -> None:
    from tests.server.study.pgserver import _free_port

    url = f"postgresql+psycopg://grasp@127.0.0.1:{_free_port()}/none"
    with pytest.raises(UserError, match="could not open or migrate"):
        open_database(url)


def test_upgrade_times_completed_sessions_by_their_sixth_mark(tmp_path: Path) -> None:
    """A database written before session time was the sixth mark: its completed
    sessions get ``stop_s`` = the old time and ``duration_s`` = the sixth mark; one
    stopped with fewer marks becomes incomplete (out of the results)."""
    from server.db.engine import make_engine, upgrade

    url = sqlite_url(tmp_path / "old.db")
    engine = make_engine(url)
    upgrade(engine, url, "0002_auth")
    with engine.begin() as c:
        c.execute(
            text(
                'INSERT INTO participants (id, code, "index", seed, first_mode, notes, '
                "created_at) VALUES (1, 'P01', 0, 1, 'shared', '', '2026-12-01 10:00:00')"
            )
        )
        for sid, marks, stopped in ((1, 6, 21.06), (2, 3, 9.5)):
            c.execute(
                text(
                    "INSERT INTO study_sessions (id, participant_id, ordinal, attempt, mode, "
                    "set_index, permutation, start_number, status, duration_s, "
                    "counting_errors, marks) VALUES (:id, 1, :o, 0, 'shared', 0, '[0, 1, 2]', "
                    "90, 'completed', :d, 0, :m)"
                ),
                {"id": sid, "o": sid - 1, "d": stopped, "m": marks},
            )
            kinds = ["start"] + ["mark"] * marks + ["stop"]
            times = [0.0] + [3.0 * (i + 1) + 0.55 * (i == 5) for i in range(marks)] + [stopped]
            for seq, (k, t) in enumerate(zip(kinds, times, strict=True)):
                c.execute(
                    text(
                        "INSERT INTO session_events (session_id, seq, t, wall, kind, data) "
                        "VALUES (:s, :q, :t, '2026-12-01 10:00:00', :k, '{}')"
                    ),
                    {"s": sid, "q": seq, "t": t, "k": k},
                )
    engine.dispose()
    db = open_database(url)
    try:
        with db.engine.connect() as c:
            rows = c.execute(
                text("SELECT id, status, duration_s, stop_s FROM study_sessions ORDER BY id")
            ).all()
        assert [tuple(r) for r in rows] == [
            (1, "completed", pytest.approx(18.55), pytest.approx(21.06)),
            (2, "incomplete", None, pytest.approx(9.5)),
        ]
    finally:
        db.close()
