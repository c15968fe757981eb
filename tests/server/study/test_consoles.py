"""Several consoles on one study database: each has its own writer, a console starting
up never interrupts another live console's session, and concurrent consoles writing
different participants' sessions (with a dashboard reading) keep every event in order.

The PostgreSQL tests run against the private server of :mod:`tests.server.study.pgserver`;
SQLite allows one console per file and refuses a second."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from core.errors import UserError
from server.db.engine import Database, open_database, sqlite_url
from server.study.schemas import ParticipantCreate
from server.study.service import Conflict, StudyService
from tests.server.study.conftest import events_on_disk


class Consoles:
    """Opens consoles (each a StudyService with its own engine, as in separate
    processes) on one URL and closes whatever is left at the end."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.open: list[tuple[StudyService, Database]] = []

    def console(self, *, recover: bool = True) -> StudyService:
        db = open_database(self.url)
        try:
            svc = StudyService(db, recover=recover)
        except BaseException:
            db.close()
            raise
        self.open.append((svc, db))
        return svc

    def stop(self, svc: StudyService) -> None:
        """The console goes away without stopping its session (like a crash: on
        PostgreSQL its connections end, and its lease with them)."""
        for i, (s, db) in enumerate(self.open):
            if s is svc:
                s.close()
                db.close()
                del self.open[i]
                return

    def close(self) -> None:
        for s, db in self.open:
            s.close()
            db.close()


@pytest.fixture
def pg_consoles(pg_url: str) -> Iterator[Consoles]:
    c = Consoles(pg_url)
    yield c
    c.close()


def _together(*fns: Callable[[], Any]) -> list[Any]:
    """Run ``fns`` on threads released at once; their results (or exceptions)."""
    barrier = threading.Barrier(len(fns))
    out: list[Any] = [None] * len(fns)

    def run(i: int) -> None:
        barrier.wait()
        try:
            out[i] = fns[i]()
        except BaseException as e:
            out[i] = e

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(fns))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    return out


def test_starting_console_leaves_a_live_consoles_session_running(pg_consoles: Consoles) -> None:
    a = pg_consoles.console()
    p1 = a.create_participant(ParticipantCreate(code="P01", seed=1))
    s1 = a.start_next(p1.id)
    assert s1.events[0].data["console"] == a.console

    b = pg_consoles.console()  # a second console starts up while A runs P01's session
    assert b.recovered == []
    assert b.session(s1.id).status == "running"
    assert a.mark(s1.id).marks == 1  # A goes on undisturbed
    with pytest.raises(Conflict, match="another console"):
        b.start_next(p1.id)  # one participant, one arm: not on two consoles at once
    p2 = b.create_participant(ParticipantCreate(code="P02", seed=2))
    s2 = b.start_next(p2.id)

    pg_consoles.stop(a)  # A dies with P01's session running
    c = pg_consoles.console()
    assert c.recovered == [s1.id]  # A's session is interrupted, B's (alive) is not
    assert c.session(s1.id).status == "interrupted"
    assert c.session(s2.id).status == "running"
    r = c.resume(s1.id)  # any console can take an interrupted session over
    assert r.status == "running" and r.marks == 1
    assert r.events[-1].data["console"] == c.console
    assert b.mark(s2.id).marks == 1
    assert pg_consoles.console().recovered == []  # B and C are both alive


def test_starting_a_dead_consoles_participant_interrupts_its_session(
    pg_consoles: Consoles,
) -> None:
    a = pg_consoles.console()
    b = pg_consoles.console()
    p = a.create_participant(ParticipantCreate(code="P01"))
    s = a.start_next(p.id)
    pg_consoles.stop(a)  # nobody restarts A; B is already up
    with pytest.raises(Conflict, match="interrupted"):
        b.start_next(p.id)
    assert b.session(s.id).status == "interrupted"
    assert [e.kind for e in b.session(s.id).events] == ["start", "interrupted"]
    assert b.resume(s.id).status == "running"


def test_one_participant_started_on_two_consoles_at_once_runs_once(
    pg_consoles: Consoles,
) -> None:
    a, b = pg_consoles.console(), pg_consoles.console()
    p = a.create_participant(ParticipantCreate(code="P01"))
    out = _together(lambda: a.start_next(p.id), lambda: b.start_next(p.id))
    started = [x for x in out if not isinstance(x, BaseException)]
    refused = [x for x in out if isinstance(x, BaseException)]
    assert len(started) == 1 and len(refused) == 1, out
    assert isinstance(refused[0], Conflict), refused
    detail = a.participant(p.id)
    assert [x.status for x in detail.schedule].count("running") == 1


def test_concurrent_consoles_write_their_own_participants(pg_consoles: Consoles) -> None:
    consoles = [pg_consoles.console() for _ in range(3)]
    dashboard = pg_consoles.console(recover=False)  # reads only, like the dashboard

    def enroll(svc: StudyService, k: int) -> list[int]:
        return [svc.create_participant(ParticipantCreate(code=f"C{k}P{i}")).id for i in range(4)]

    pids = _together(*(lambda svc=svc, k=k: enroll(svc, k) for k, svc in enumerate(consoles)))
    assert not any(isinstance(x, BaseException) for x in pids), pids
    people = dashboard.participants()
    assert sorted(p.index for p in people) == list(range(12))  # no index handed out twice
    assert all(p.first_mode == ("shared" if p.index % 2 == 0 else "manual") for p in people)

    reads: list[int] = []
    stop_reading = threading.Event()

    def read() -> None:  # the dashboard polls while the consoles write
        while not stop_reading.is_set():
            for p in dashboard.participants():
                assert 0 <= p.completed <= 2
            dashboard.results()
            reads.append(1)

    def run(svc: StudyService, mine: list[int]) -> list[int]:
        sids = []
        for pid in mine[:2]:
            s = svc.start_next(pid)
            for step in range(6):
                for i in range(20):
                    svc.record("wrist", {"step": step, "i": i})
                svc.mark(s.id)
            svc.stop(s.id)
            sids.append(s.id)
        return sids

    reader = threading.Thread(target=read)
    reader.start()
    try:
        sids = _together(
            *(lambda svc=svc, m=m: run(svc, m) for svc, m in zip(consoles, pids, strict=True))
        )
    finally:
        stop_reading.set()
        reader.join(60)
    assert not any(isinstance(x, BaseException) for x in sids), sids
    assert reads, "the dashboard never read"
    for sid in (x for group in sids for x in group):
        ev = events_on_disk(pg_consoles.url, sid)
        assert [q for q, _, _ in ev] == list(range(len(ev)))  # gap-free, in order
        kinds = [k for _, k, _ in ev]
        assert kinds[0] == "start" and kinds[-1] == "stop"
        assert kinds.count("mark") == 6 and kinds.count("wrist") == 120
    done = {p.code: p.completed for p in dashboard.participants()}
    assert done == {f"C{k}P{i}": (1 if i < 2 else 0) for k in range(3) for i in range(4)}


def test_sqlite_refuses_a_second_console_on_one_file(tmp_path: Path) -> None:
    c = Consoles(sqlite_url(tmp_path / "study.db"))
    try:
        a = c.console()
        p = a.create_participant(ParticipantCreate(code="P01"))
        s = a.start_next(p.id)
        with pytest.raises(UserError, match="another console is already recording"):
            c.console()
        reader = c.console(recover=False)  # grasp study results beside a console
        assert reader.session(s.id).status == "running"
        c.stop(a)
        b = c.console()  # the lock went with A
        assert b.recovered == [s.id]
    finally:
        c.close()


def _console_leases(url: str) -> int:
    from sqlalchemy import create_engine, text
    from sqlalchemy.pool import NullPool

    from server.study.consoles import LOCK_CLASS

    engine = create_engine(url, poolclass=NullPool)
    try:
        with engine.connect() as c:
            n = c.execute(
                text(
                    "SELECT count(*) FROM pg_locks WHERE locktype = 'advisory' "
                    "AND classid = :k AND granted AND database = "
                    "(SELECT oid FROM pg_database WHERE datname = current_database())"
                ),
                {"k": LOCK_CLASS},
            ).scalar()
    finally:
        engine.dispose()
    return int(n or 0)


def test_grasp_serve_on_postgresql_holds_a_console_lease(
    pg_url: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`grasp serve --database postgresql+psycopg://…` migrates the database and runs
    the study store as a console (its lease is held while it serves, gone after)."""
    import os
    import signal

    from grasp.cli import main
    from server.db.engine import current_revision, head_revision
    from server.runtime import assembly as console_mod
    from tests.server.conftest import make_console

    console, _ = make_console()
    monkeypatch.setattr(console_mod, "build_console", lambda config: console)
    monkeypatch.setenv("GRASP_LOOP_PROCESS", "false")  # the injected console, in process
    real_start = console.start
    seen: list[int] = []

    def start(timeout: float = 60.0) -> None:
        real_start(timeout)
        seen.append(_console_leases(pg_url))
        os.kill(os.getpid(), signal.SIGTERM)  # handled: stops the console

    monkeypatch.setattr(console, "start", start)
    assert main(["serve", "--port", "0", "--no-viser", "--database", pg_url]) == 0
    assert "console:  http://127.0.0.1:" in capsys.readouterr().out
    assert seen == [1]
    assert _console_leases(pg_url) == 0
    db = open_database(pg_url, migrate=False)
    try:
        assert current_revision(db.engine) == head_revision()
    finally:
        db.close()
