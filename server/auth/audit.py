"""The audit log: logins (success and failure), logouts, lease and settings changes,
user changes. Each entry is committed before the call returns; what refused logins
write is bounded (:class:`FailureAudit`)."""

from __future__ import annotations

import collections
import datetime as dt
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, select

from server.db.engine import Database
from server.db.tables import AuditEntry

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AuditRecord:
    id: int
    t: dt.datetime
    username: str | None
    action: str
    detail: dict[str, Any] | None


class AuditLog:
    def __init__(self, db: Database) -> None:
        self.db = db

    def write(self, action: str, username: str | None, **detail: Any) -> None:
        with self.db.session() as s:
            s.add(AuditEntry(username=username, action=action, detail=detail or None))
        log.info("audit %s by %s %s", action, username, detail or "")

    def entries(
        self, *, limit: int = 100, before_id: int | None = None, action: str | None = None
    ) -> list[AuditRecord]:
        """Newest first."""
        q = select(AuditEntry).order_by(AuditEntry.id.desc()).limit(limit)
        if before_id is not None:
            q = q.where(AuditEntry.id < before_id)
        if action is not None:
            q = q.where(AuditEntry.action == action)
        with self.db.session() as s:
            return [AuditRecord(e.id, e.t, e.username, e.action, e.detail) for e in s.scalars(q)]

    def count(self) -> int:
        with self.db.session() as s:
            return int(s.scalar(select(func.count(AuditEntry.id))) or 0)


#: Rows that refused logins (``login.failure``, ``login.throttled``) may add to the
#: audit log per :data:`FAILURE_WINDOW_S`; beyond that they are counted, and the count
#: is written as one ``audit.suppressed`` row when the next window opens.
FAILURE_ROWS = 60
FAILURE_WINDOW_S = 60.0


class FailureAudit:
    """The audit log for what anyone can cause without a session: bounded, so a flood
    of refused logins (from many addresses, or one-time links with junk tokens) cannot
    grow the database faster than ``rows`` per ``window_s``."""

    def __init__(
        self,
        audit: AuditLog,
        clock: Callable[[], float],
        *,
        rows: int = FAILURE_ROWS,
        window_s: float = FAILURE_WINDOW_S,
    ) -> None:
        self.audit = audit
        self._clock = clock
        self.rows, self.window_s = rows, window_s
        self._lock = threading.Lock()
        self._window_start = -math.inf
        self._used = 0
        self._suppressed: collections.Counter[str] = collections.Counter()
        self._suppressed_since: float | None = None

    def write(self, action: str, username: str | None, **detail: Any) -> bool:
        """Write the row if this window has room; False when it was only counted."""
        now = self._clock()
        summary: dict[str, Any] | None = None
        with self._lock:
            if now >= self._window_start + self.window_s:
                if self._suppressed:
                    summary = {
                        "count": sum(self._suppressed.values()),
                        "actions": dict(self._suppressed),
                        "since": self._suppressed_since,
                    }
                    self._suppressed.clear()
                    self._suppressed_since = None
                self._window_start, self._used = now, 0
            room = self._used < self.rows
            if room:
                self._used += 1 + (summary is not None)
            else:
                self._suppressed[action] += 1
                if self._suppressed_since is None:
                    self._suppressed_since = now
        if summary is not None:
            self.audit.write("audit.suppressed", None, **summary)
        if room:
            self.audit.write(action, username, **detail)
        return room
