"""Session time is the time of the sixth mark; the time of Stop is kept as ``stop_s``.

Adds ``study_sessions.stop_s`` and rewrites the ``completed`` sessions of an existing
database: ``stop_s`` gets the old ``duration_s`` (the time of Stop), ``duration_s``
becomes the session time of the sixth mark, and a completed session with fewer than six
marks becomes ``incomplete`` with no time, so it no longer counts in the results.

Revision ID: 0003_sixth_mark
Revises: 0002_auth
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003_sixth_mark"
down_revision = "0002_auth"
branch_labels = None
depends_on = None

sessions = sa.table(
    "study_sessions",
    sa.column("id", sa.Integer),
    sa.column("status", sa.String),
    sa.column("duration_s", sa.Float),
    sa.column("stop_s", sa.Float),
)
events = sa.table(
    "session_events",
    sa.column("session_id", sa.Integer),
    sa.column("seq", sa.Integer),
    sa.column("t", sa.Float),
    sa.column("kind", sa.String),
)


def upgrade() -> None:
    with op.batch_alter_table("study_sessions") as b:
        b.add_column(sa.Column("stop_s", sa.Float(), nullable=True))
    completed = sessions.c.status == "completed"
    op.execute(sa.update(sessions).where(completed).values(stop_s=sessions.c.duration_s))
    # Before this revision there were no undo events: the sixth mark event is the sixth mark.
    sixth = (
        sa.select(events.c.t)
        .where(events.c.session_id == sessions.c.id, events.c.kind == "mark")
        .order_by(events.c.seq)
        .limit(1)
        .offset(5)
        .scalar_subquery()
    )
    op.execute(sa.update(sessions).where(completed).values(duration_s=sixth))
    op.execute(
        sa.update(sessions)
        .where(completed, sessions.c.duration_s.is_(None))
        .values(status="incomplete")
    )


def downgrade() -> None:
    op.execute(
        sa.update(sessions)
        .where(sessions.c.status.in_(("completed", "incomplete")))
        .values(duration_s=sessions.c.stop_s, status="completed")
    )
    with op.batch_alter_table("study_sessions") as b:
        b.drop_column("stop_s")
