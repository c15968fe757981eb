"""Crash safety: kill -9 a real study server mid-session, restart it, and find every
acknowledged event on disk and the session marked interrupted; then resume and redo.
On PostgreSQL the same with a second console running its own session throughout."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from server.db.engine import open_database, sqlite_url
from tests.server.study.conftest import USERS, add_users, events_on_disk
from tests.server.study.pgserver import PgServer

ROOT = Path(__file__).resolve().parents[3]


class Server:
    def __init__(self, db: Path | str) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        where = ["--db-url", db] if isinstance(db, str) else ["--db", str(db)]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "grasp", "study", "serve", *where, "--port", "0"],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        assert self.proc.stdout is not None
        for line in self.proc.stdout:  # ends at EOF if the server dies
            self.lines.append(line.rstrip())
            if line.startswith("study API: "):
                self.url = line.split(": ", 1)[1].strip().removesuffix("/api")
                return
        raise AssertionError(f"the study server did not start: {self.lines}")

    def kill9(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(30)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(30)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def _client(url: str) -> httpx.Client:
    c = httpx.Client(base_url=url, timeout=30)
    r = c.post("/api/login", json={"username": "clara", "password": USERS["clara"][0]})
    r.raise_for_status()
    c.headers["Authorization"] = f"Bearer {r.json()['token']}"
    return c


@pytest.mark.slow
def test_kill_mid_session_then_resume_and_redo(tmp_path: Path) -> None:
    db = tmp_path / "crash.db"
    d = open_database(sqlite_url(db))
    add_users(d)
    d.close()
    a = Server(db)
    try:
        with contextlib.closing(_client(a.url)) as c:
            pid = c.post("/api/participants", json={"code": "P01", "seed": 9}).json()["id"]
            s = c.post("/api/sessions", json={"participant_id": pid}).json()
            for _ in range(3):
                assert c.post(f"/api/sessions/{s['id']}/mark").status_code == 200
            assert c.post(f"/api/sessions/{s['id']}/counting-error").status_code == 200
            before = c.get(f"/api/sessions/{s['id']}").json()
        a.kill9()  # no shutdown code runs
    finally:
        a.stop()
    assert [e["kind"] for e in before["events"]] == [
        "start",
        "mark",
        "mark",
        "mark",
        "counting_error",
    ]

    b = Server(db)
    try:
        assert f"interrupted sessions: [{s['id']}]" in b.lines
        with contextlib.closing(_client(b.url)) as c:
            after = c.get(f"/api/sessions/{s['id']}").json()
            assert after["status"] == "interrupted"
            assert after["events"][:-1] == before["events"]  # everything acknowledged is there
            assert after["events"][-1]["kind"] == "interrupted"
            assert after["counting_errors"] == 1 and after["marks"] == 3
            r = c.post(f"/api/sessions/{s['id']}/resume").json()
            assert r["status"] == "running" and r["instruction"]["step"] == 3
            for _ in range(3):
                assert c.post(f"/api/sessions/{s['id']}/mark").status_code == 200
            done = c.post(f"/api/sessions/{s['id']}/stop").json()
            assert done["status"] == "completed" and done["marks"] == 6
            new = c.post(f"/api/sessions/{s['id']}/redo").json()
            assert new["status"] == "scheduled" and new["ordinal"] == s["ordinal"]
            nxt = c.post("/api/sessions", json={"participant_id": pid}).json()
            assert nxt["id"] == new["id"] and nxt["attempt"] == 1
    finally:
        b.stop()


def _wait_for_lease_release(url: str, console: str) -> None:
    """Block until the server has dropped ``console``'s lease (its connection ended)."""
    import psycopg
    from sqlalchemy.engine import make_url

    from server.study.consoles import LOCK_CLASS, lock_key

    dsn = make_url(url).set(drivername="postgresql").render_as_string(hide_password=False)
    with psycopg.connect(dsn, autocommit=True) as c:
        c.execute("SET statement_timeout = '60s'")
        c.execute("SELECT pg_advisory_lock(%s, %s)", (LOCK_CLASS, lock_key(console)))
        c.execute("SELECT pg_advisory_unlock(%s, %s)", (LOCK_CLASS, lock_key(console)))


@pytest.mark.slow
def test_postgresql_kill_one_console_of_two_mid_session(pg_url: str) -> None:
    d = open_database(pg_url)
    add_users(d)
    d.close()
    a = Server(pg_url)
    b: Server | None = None
    a2: Server | None = None
    try:
        with contextlib.closing(_client(a.url)) as ca:
            p1 = ca.post("/api/participants", json={"code": "P01", "seed": 9}).json()["id"]
            s1 = ca.post("/api/sessions", json={"participant_id": p1}).json()
            for _ in range(3):
                assert ca.post(f"/api/sessions/{s1['id']}/mark").status_code == 200
            assert ca.post(f"/api/sessions/{s1['id']}/counting-error").status_code == 200
            before = ca.get(f"/api/sessions/{s1['id']}").json()

            b = Server(pg_url)  # a second console starts up while A runs P01's session
            assert not any(x.startswith("interrupted sessions") for x in b.lines), b.lines
            with contextlib.closing(_client(b.url)) as cb:
                assert cb.get(f"/api/sessions/{s1['id']}").json()["status"] == "running"
                r = cb.post("/api/sessions", json={"participant_id": p1})
                assert r.status_code == 409 and "another console" in r.json()["detail"]
                p2 = cb.post("/api/participants", json={"code": "P02"}).json()
                assert p2["index"] == 1 and p2["first_mode"] == "manual"
                s2 = cb.post("/api/sessions", json={"participant_id": p2["id"]}).json()
                assert cb.post(f"/api/sessions/{s2['id']}/mark").status_code == 200
                assert ca.post(f"/api/sessions/{s1['id']}/mark").status_code == 200
                before = ca.get(f"/api/sessions/{s1['id']}").json()
        a.kill9()  # console A dies mid-session; B keeps running P02's
        _wait_for_lease_release(pg_url, before["events"][0]["data"]["console"])

        a2 = Server(pg_url)
        assert f"interrupted sessions: [{s1['id']}]" in a2.lines  # A's, not B's
        with contextlib.closing(_client(a2.url)) as c, contextlib.closing(_client(b.url)) as cb:
            after = c.get(f"/api/sessions/{s1['id']}").json()
            assert after["status"] == "interrupted"
            assert after["events"][:-1] == before["events"]  # everything acknowledged
            assert after["events"][-1]["kind"] == "interrupted"
            assert after["marks"] == 4 and after["counting_errors"] == 1
            assert c.get(f"/api/sessions/{s2['id']}").json()["status"] == "running"
            assert cb.post(f"/api/sessions/{s2['id']}/mark").json()["marks"] == 2
            r = c.post(f"/api/sessions/{s1['id']}/resume").json()
            assert r["status"] == "running" and r["instruction"]["step"] == 4
            for _ in range(2):
                assert c.post(f"/api/sessions/{s1['id']}/mark").status_code == 200
            done = c.post(f"/api/sessions/{s1['id']}/stop").json()
            assert done["status"] == "completed" and done["marks"] == 6
            for _ in range(4):  # a session counts in the results with all six marks
                assert cb.post(f"/api/sessions/{s2['id']}/mark").status_code == 200
            assert cb.post(f"/api/sessions/{s2['id']}/stop").json()["status"] == "completed"
            res = cb.get("/api/participants").json()  # the dashboard's view from either
            assert [(x["code"], x["completed"]) for x in res] == [("P01", 1), ("P02", 1)]
    finally:
        for srv in (a, b, a2):
            if srv is not None:
                srv.stop()


def test_postgresql_server_crash_keeps_acknowledged_events(
    pg_server: PgServer, pg_url: str
) -> None:
    """The database server itself crashes (immediate shutdown: no checkpoint, WAL replay
    at restart) mid-session: every acknowledged event is back after the restart, and
    the console writes on over fresh connections."""
    from server.study.schemas import ParticipantCreate
    from server.study.service import StudyService

    db = open_database(pg_url)
    svc = StudyService(db)
    try:
        p = svc.create_participant(ParticipantCreate(code="P01", seed=3))
        s = svc.start_next(p.id)
        for _ in range(2):
            svc.mark(s.id)
        svc.counting_error(s.id)
        pg_server.stop("immediate")  # like kill -9 of the PostgreSQL server
        pg_server.start()
        kinds = [k for _, k, _ in events_on_disk(pg_url, s.id)]
        assert kinds == ["start", "mark", "mark", "counting_error"]
        assert svc.mark(s.id).marks == 3  # the writer reconnects (pool_pre_ping)
        # the lock went with the old server; the console's lease check takes it again
        # (its thread does this every CHECK_S seconds), so a console starting now
        # leaves the running session alone
        assert svc.lease is not None and svc.lease.check()
        db2 = open_database(pg_url)
        other = StudyService(db2)
        try:
            assert other.recovered == []
        finally:
            other.close()
            db2.close()
        for _ in range(3):  # all six marks: a session with fewer is stopped as incomplete
            svc.mark(s.id)
        assert svc.stop(s.id).status == "completed"
        assert [k for _, k, _ in events_on_disk(pg_url, s.id)][-2:] == ["mark", "stop"]
    finally:
        svc.close()
        db.close()
