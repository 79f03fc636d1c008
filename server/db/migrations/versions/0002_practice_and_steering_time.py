"""Practice trials, and the steering time of a trial.

``trial.kind`` admits ``practice`` (a free-steering trial before the first recorded block, logged but never
analysed as a condition). ``trial.steering_s`` is the time the participant steered: the trial's steps over the
control rate, without the countdown before it or the outcome's pause after it.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-16 06:00:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | Sequence[str] | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

OLD_KINDS = "kind IN ('familiarisation', 'prediction', 'teleop')"
NEW_KINDS = "kind IN ('familiarisation', 'prediction', 'practice', 'teleop')"


def upgrade() -> None:
    """Add ``trial.steering_s``; admit ``practice`` trials."""
    # Batch mode: SQLite cannot alter a CHECK constraint in place, so the table is copied (PostgreSQL alters it).
    with op.batch_alter_table("trial", table_kwargs={"sqlite_autoincrement": True}) as batch:
        batch.add_column(sa.Column("steering_s", sa.Double(), nullable=True))
        batch.drop_constraint(op.f("ck_trial_kind"), type_="check")
        batch.create_check_constraint(op.f("ck_trial_kind"), NEW_KINDS)


def downgrade() -> None:
    """Back to revision 0001 (practice trials are deleted first: the old constraint refuses them)."""
    op.execute("DELETE FROM trial WHERE kind = 'practice'")
    with op.batch_alter_table("trial", table_kwargs={"sqlite_autoincrement": True}) as batch:
        batch.drop_constraint(op.f("ck_trial_kind"), type_="check")
        batch.create_check_constraint(op.f("ck_trial_kind"), OLD_KINDS)
        batch.drop_column("steering_s")
