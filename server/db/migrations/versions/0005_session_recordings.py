"""Study sessions link to their MCAP recordings (docs/recording.md).

Revision ID: 0005_recordings
Revises: 0004_revoked
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005_recordings"
down_revision = "0004_revoked"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("study_sessions") as b:
        b.add_column(
            sa.Column("recordings", sa.JSON(), nullable=False, server_default=sa.text("'[]'"))
        )


def downgrade() -> None:
    with op.batch_alter_table("study_sessions") as b:
        b.drop_column("recordings")
