"""ORM tables of the user study: participants, their scheduled sessions, and events.

A participant's whole schedule (24 sessions: 12 per control mode) is written as
``sessions`` rows with status ``scheduled`` when the participant is created.
Session status moves ``scheduled → running → completed`` (six marks; ``incomplete`` when
stopped with fewer, which does not count in the results); a server that stops while a
session runs leaves it ``running`` and the next start-up marks it ``interrupted``; an
interrupted (or completed) session can be *resumed* (``running`` again, events append)
or *redone* (the row becomes ``redone`` and a fresh ``scheduled`` attempt of the same
schedule slot is added; incomplete and completed sessions can be redone too). Only
``completed`` sessions count in the results, with ``duration_s`` = the session time of
the sixth mark; ``stop_s`` is the session time when Stop was pressed.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (
    JSON,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship

from server.db.tables import Base, utcnow

#: Session states (see the module docstring).
SESSION_STATES: tuple[str, ...] = (
    "scheduled",
    "running",
    "completed",
    "incomplete",
    "interrupted",
    "redone",
)


class Participant(Base):
    """A study participant; ``index`` (0, 1, 2, …) decides the mode order."""

    __tablename__ = "participants"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    code: Mapped[str] = mapped_column(String(64), unique=True, nullable=False)
    index: Mapped[int] = mapped_column(Integer, nullable=False)
    seed: Mapped[int] = mapped_column(Integer, nullable=False)
    first_mode: Mapped[str] = mapped_column(String(16), nullable=False)
    notes: Mapped[str] = mapped_column(String(1000), nullable=False, default="")
    created_at: Mapped[dt.datetime] = mapped_column(
        DateTime(timezone=True), nullable=False, default=utcnow
    )

    sessions: Mapped[list[StudySession]] = relationship(
        back_populates="participant", order_by="StudySession.id"
    )


class StudySession(Base):
    """One timed session (six grasp-and-place actions) of one participant."""

    __tablename__ = "study_sessions"
    __table_args__ = (
        UniqueConstraint("participant_id", "ordinal", "attempt", name="uq_session_slot"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    participant_id: Mapped[int] = mapped_column(
        ForeignKey("participants.id", ondelete="CASCADE"), nullable=False, index=True
    )
    ordinal: Mapped[int] = mapped_column(Integer, nullable=False)  # 0..23 in the schedule
    attempt: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    mode: Mapped[str] = mapped_column(String(16), nullable=False)  # shared | manual
    set_index: Mapped[int] = mapped_column(Integer, nullable=False)  # 0 or 1
    # permutation[k] = the near-row column (0..2) that object k starts on
    permutation: Mapped[list[int]] = mapped_column(JSON, nullable=False)
    start_number: Mapped[int] = mapped_column(Integer, nullable=False)  # 80..100
    status: Mapped[str] = mapped_column(String(16), nullable=False, default="scheduled")
    started_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True))
    stopped_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True))
    # session time of the sixth mark: the session's time in the results
    duration_s: Mapped[float | None] = mapped_column(Float)
    stop_s: Mapped[float | None] = mapped_column(Float)  # session time of Stop
    counting_errors: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    marks: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    # file names of the session's MCAP recordings (one per start or resume), in order
    recordings: Mapped[list[str]] = mapped_column(
        JSON, nullable=False, default=list, server_default=text("'[]'")
    )

    participant: Mapped[Participant] = relationship(back_populates="sessions")


class SessionEvent(Base):
    """One recorded event of a session, in order (``seq``) with its session time ``t``.

    ``kind``: ``start``, ``stop``, ``mark``, ``counting_error``, ``undo`` (data
    ``undoes``: the seq of the mark or counting error it cancels), ``note`` (data
    ``for_seq``, ``note``: a counting error's edited note), ``resume``, ``interrupted``,
    ``manual``, ``autonomous``, ``estimate``, ``wrist``, ``mode``.
    """

    __tablename__ = "session_events"
    __table_args__ = (Index("ix_session_events_session_seq", "session_id", "seq", unique=True),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(
        ForeignKey("study_sessions.id", ondelete="CASCADE"), nullable=False
    )
    seq: Mapped[int] = mapped_column(Integer, nullable=False)
    t: Mapped[float] = mapped_column(Float, nullable=False)  # s since the session started
    wall: Mapped[dt.datetime] = mapped_column(
        DateTime(timezone=True), nullable=False, default=utcnow
    )
    kind: Mapped[str] = mapped_column(String(32), nullable=False)
    data: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False, default=dict)
