"""The experimenter's console: paused recruitment and preview participants.

``study.recruitment_paused``: the join link of a paused study shows a polite page. ``participant.preview``: a test
walk from the console, without a seat and left out of the analysis.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-17 06:00:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | Sequence[str] | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

FLAGS = (("study", "recruitment_paused", {}), ("participant", "preview", {"sqlite_autoincrement": True}))


def upgrade() -> None:
    """Add the two flags, false for every existing row."""
    for table, column, kwargs in FLAGS:
        # Existing rows get false from a server default, which is then dropped: the models set the value.
        with op.batch_alter_table(table, table_kwargs=kwargs) as batch:
            batch.add_column(sa.Column(column, sa.Boolean(), nullable=False, server_default=sa.false()))
        with op.batch_alter_table(table, table_kwargs=kwargs) as batch:
            batch.alter_column(column, server_default=None)


def downgrade() -> None:
    """Back to revision 0002 (preview participants are deleted first: the older schema cannot tell them apart)."""
    op.execute("DELETE FROM participant WHERE preview")
    for table, column, kwargs in FLAGS:
        with op.batch_alter_table(table, table_kwargs=kwargs) as batch:
            batch.drop_column(column)
