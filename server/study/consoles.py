"""Which console runs a session, and whether that console is still alive.

Several consoles may share one study database (a clinic: one console per arm and room).
Each recording :class:`server.study.service.StudyService` is a *console* with a random
token, written into the ``start`` and ``resume`` events of the sessions it runs
(``data["console"]``). While it is up it holds a :class:`ConsoleLease`:

- **PostgreSQL**: a session-level advisory lock keyed by the token, held on a dedicated
  connection. The server drops it the moment that connection ends — a clean stop, a
  ``kill -9`` or, for a host that vanished, after the TCP keepalive set below (about
  30 s). A console is alive exactly while its lock is held, so another console asks the
  server (``pg_try_advisory_xact_lock``) instead of trusting clocks or heartbeats.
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
import zlib
from pathlib import Path
from typing import IO, Any

from sqlalchemy import Connection, func, select, text
from sqlalchemy.orm import Session

from core.errors import UserError
from server.db import Database
from server.study.models import SessionEvent

log = logging.getLogger(__name__)

#: First key of every console advisory lock (the second is the token's CRC-32), so the
#: console's locks cannot collide with other users of the same PostgreSQL database.
LOCK_CLASS = 0x47524153  # "GRAS"

#: Server-side TCP keepalive of the lease connection: a console whose host vanished
#: (power cut, network gone) loses its lease after about idle + interval × count s.
KEEPALIVE = {"tcp_keepalives_idle": 10, "tcp_keepalives_interval": 5, "tcp_keepalives_count": 4}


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

    def acquire(self) -> None:
        if self.dialect == "postgresql":
            conn = self.db.engine.connect().execution_options(isolation_level="AUTOCOMMIT")
            try:
                for name, value in KEEPALIVE.items():
                    conn.execute(text(f"SET {name} = {int(value)}"))
                got = conn.scalar(
                    select(func.pg_try_advisory_lock(LOCK_CLASS, lock_key(self.token)))
                )
            except BaseException:
                conn.close()
                raise
            if not got:  # tokens are random: only a CRC-32 collision gets here
                conn.close()
                raise UserError("another console holds this console's lock; start it again")
            self._conn = conn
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

    def release(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(Exception):
                # invalidate, not close: a pooled connection would keep the lock
                self._conn.invalidate()
                self._conn.close()
            self._conn = None
        if self._file is not None:
            self._file.close()  # closing the descriptor drops the flock
            self._file = None
