"""A study service with a fake clock on a temporary database: every test that uses
``db`` (or ``service``) runs on an SQLite file and on a fresh database of a private
PostgreSQL server (:mod:`tests.server.study.pgserver`, started once per test run)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy.engine import make_url

from server.auth.service import Auth
from server.db.engine import Database, open_database, sqlite_url
from server.study.service import StudyService
from tests.server.study import pgserver

#: username → (password, role) of the accounts the study tests use
USERS: dict[str, tuple[str, str]] = {
    "clara": ("clinician-pass-1", "clinician"),
    "otto": ("observer-pass-1", "observer"),
    "olga": ("operator-pass-1", "operator"),
}


def add_users(db: Database) -> Auth:
    auth = Auth(db)
    for name, (password, role) in USERS.items():
        if auth.users.get(name) is None:
            auth.add_user(name, password, role, by=None)
    return auth


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def advance(self, dt: float) -> None:
        self.now += dt


@pytest.fixture(scope="session")
def pg_server() -> Iterator[pgserver.PgServer]:
    """One private PostgreSQL cluster for the whole run (skips where it cannot run)."""
    reason = pgserver.skip_reason()
    if reason is not None:
        pytest.skip(reason)
    bindir = pgserver.find_bindir()
    assert bindir is not None
    server = pgserver.PgServer(bindir)
    try:
        server.init()
        server.start()
        yield server
    finally:
        server.close()


@pytest.fixture
def pg_url(pg_server: pgserver.PgServer) -> Iterator[str]:
    """The URL of a fresh, empty PostgreSQL database (dropped afterwards)."""
    url = pg_server.database()
    yield url
    pg_server.drop(url)


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    return tmp_path / "study.db"


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, db_path: Path) -> str:
    if request.param == "sqlite":
        return sqlite_url(db_path)
    return str(request.getfixturevalue("pg_url"))


@pytest.fixture
def db(db_url: str) -> Iterator[Database]:
    d = open_database(db_url)
    yield d
    d.close()


def events_on_disk(url: str, sid: int) -> list[tuple[int, str, float]]:
    """``(seq, kind, t)`` of a session's events read through a separate raw DB-API
    connection (sqlite3 or psycopg), not the service's engine."""
    u = make_url(url)
    sql = "SELECT seq, kind, t FROM session_events WHERE session_id = {} ORDER BY seq"
    if u.get_backend_name() == "sqlite":
        import sqlite3

        con = sqlite3.connect(str(u.database))
        try:
            rows = con.execute(sql.format("?"), (sid,)).fetchall()
        finally:
            con.close()
    else:
        import psycopg

        dsn = u.set(drivername="postgresql").render_as_string(hide_password=False)
        with psycopg.connect(dsn) as pc:
            rows = pc.execute(sql.format("%s"), (sid,)).fetchall()
    return [(int(a), str(b), float(c)) for a, b, c in rows]


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def service(db: Database, clock: FakeClock) -> Iterator[StudyService]:
    svc = StudyService(db, clock=clock)
    yield svc
    svc.close()
