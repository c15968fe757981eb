"""The audit log: logins (success and failure), logouts, lease and settings changes,
user changes. Each entry is committed before the call returns."""

from __future__ import annotations

import datetime as dt
import logging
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
