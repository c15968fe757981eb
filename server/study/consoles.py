"""Which console runs a session, and whether that console is still alive.

Several consoles may share one study database (a clinic: one console per arm and room).
Each recording :class:`server.study.service.StudyService` is a *console* with a random
token, written into the ``start`` and ``resume`` events of the sessions it runs
(``data["console"]``). While it is up it holds a :class:`ConsoleLease`:

- **PostgreSQL**: a session-level advisory lock keyed by the token, held on a dedicated
  connection. The server drops it the moment that connection ends — a clean stop, a
  ``kill -9`` or, for a host that vanished, after the TCP keepalive set below (about
  30 s). A console is alive exactly while its lock is held, so another console asks the
  server (``pg_try_advisory_xact_lock``) instead of trusting clocks or heartbeats. A
  thread checks the connection every :data:`CHECK_S` seconds and takes the lock again
  on a new one if the database server restarted.
- **SQLite** (one file on one machine): an exclusive ``flock`` on ``<file>-console.lock``
  beside the database, so a second console on the same file is refused at start-up;
  no other console can be alive, so every session left running by another token is a
  dead console's.
- Other databases: no lease; like SQLite, one console per database.

A session left ``running`` by a console that is not alive is marked ``interrupted``
by the next console that starts up, or that tries to start that participant's next
session; a live console's running session is never touched.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import threading
import zlib
from pathlib import Path
from typing import IO, Any

from sqlalchemy import Connection, func, select, text
from sqlalchemy.orm import Session

from core.errors import UserError
from server.db.engine import Database
from server.study.models import SessionEvent

log = logging.getLogger(__name__)

#: First key of every console advisory lock (the second is the token's CRC-32), so the
#: console's locks cannot collide with other users of the same PostgreSQL database.
LOCK_CLASS = 0x47524153  # "GRAS"

#: Server-side TCP keepalive of the lease connection: a console whose host vanished
#: (power cut, network gone) loses its lease after about idle + interval × count s.
KEEPALIVE = {"tcp_keepalives_idle": 10, "tcp_keepalives_interval": 5, "tcp_keepalives_count": 4}
#: How often a console checks that it still holds its PostgreSQL lock.
CHECK_S = 5.0


def lock_key(token: str) -> int:
    """The second (signed 32-bit) advisory-lock key of a console token."""
    k = zlib.crc32(token.encode())
    return k - (1 << 32) if k >= 1 << 31 else k


def session_owner(s: Session, session_id: int) -> str | None:
    """The token of the console that last started or resumed the session (None:
    recorded before consoles had tokens)."""
    data = s.scalar(
        select(SessionEvent.data)
        .where(
            SessionEvent.session_id == session_id,
            SessionEvent.kind.in_(("start", "resume")),
        )
        .order_by(SessionEvent.seq.desc())
        .limit(1)
    )
    owner = data.get("console") if isinstance(data, dict) else None
    return str(owner) if owner else None


class ConsoleLease:
    """Held by a console from start-up to :meth:`release` (see the module docstring)."""

    def __init__(self, db: Database, token: str) -> None:
        self.db = db
        self.token = token
        self.dialect = db.engine.dialect.name
        self._conn: Connection | None = None
        self._file: IO[Any] | None = None
        self._mutex = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _lock_connection(self) -> Connection:
        conn = self.db.engine.connect().execution_options(isolation_level="AUTOCOMMIT")
        try:
            for name, value in KEEPALIVE.items():
                conn.execute(text(f"SET {name} = {int(value)}"))
            got = conn.scalar(select(func.pg_try_advisory_lock(LOCK_CLASS, lock_key(self.token))))
        except BaseException:
            conn.close()
            raise
        if not got:  # tokens are random: only a CRC-32 collision gets here
            conn.close()
            raise UserError("another console holds this console's lock; start it again")
        return conn

    def acquire(self) -> None:
        if self.dialect == "postgresql":
            self._conn = self._lock_connection()
            self._thread = threading.Thread(target=self._watch, name="console-lease", daemon=True)
            self._thread.start()
        elif self.dialect == "sqlite":
            path = self.db.engine.url.database
            if not path or path == ":memory:":
                return
            lock = Path(f"{Path(path).expanduser().resolve()}-console.lock")
            f = lock.open("a")
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                f.close()
                raise UserError(
                    f"another console is already recording into {path} (it holds {lock}); "
                    f"stop it first, or use a PostgreSQL database for several consoles "
                    f"(docs/study.md)"
                ) from None
            with contextlib.suppress(OSError):
                f.truncate(0)
                f.write(f"{os.getpid()} {self.token}\n")
                f.flush()
            self._file = f

    def alive(self, s: Session, token: str | None) -> bool:
        """Whether the console ``token`` (not this one) is still up, asked inside the
        caller's transaction ``s``."""
        if token is None or token == self.token:
            return False
        if self.dialect != "postgresql":
            return False  # one console per SQLite file: the lock above sees to that
        free = s.scalar(select(func.pg_try_advisory_xact_lock(LOCK_CLASS, lock_key(token))))
        return not free

    def check(self) -> bool:
        """Make sure this console's PostgreSQL lock is held, taking it again on a new
        connection if the old one is gone (the database server restarted); False while
        the server cannot be reached. Always True on other databases."""
        if self.dialect != "postgresql":
            return True
        with self._mutex:
            if self._stop.is_set():
                return False
            if self._conn is not None:
                try:
                    self._conn.execute(text("SELECT 1"))
                    return True
                except Exception:
                    self._drop()
            try:
                self._conn = self._lock_connection()
            except Exception as e:
                log.warning("console lease: the database cannot be reached (%s)", e)
                return False
            log.warning("console lease taken again after the database connection was lost")
            return True

    def _watch(self) -> None:
        while not self._stop.wait(CHECK_S):
            self.check()

    def _drop(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(Exception):
                # invalidate, not close: a pooled connection would keep the lock
                self._conn.invalidate()
                self._conn.close()
            self._conn = None

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10)
            self._thread = None
        if self._mutex.acquire(timeout=10):  # a check may be stuck reaching the server
            try:
                self._drop()
            finally:
                self._mutex.release()
        if self._file is not None:
            self._file.close()  # closing the descriptor drops the flock
            self._file = None
