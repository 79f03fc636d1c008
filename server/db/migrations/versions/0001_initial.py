"""Initial schema: study, seat, participant, trial, step, prediction, answer, event.

Revision ID: 0001
Revises:
Create Date: 2026-12-13 19:00:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | Sequence[str] | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Written out rather than imported from server.db.models, so this revision stays fixed when the models move on.
BIG_ID = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def _timestamp(name: str, *, nullable: bool = False) -> sa.Column[object]:
    return sa.Column(name, sa.DateTime(timezone=True), nullable=nullable)


def _participant_fk(table: str) -> sa.ForeignKeyConstraint:
    """Everything a participant produced goes with them (withdrawal)."""
    name = op.f(f"fk_{table}_participant_id_participant")
    return sa.ForeignKeyConstraint(["participant_id"], ["participant.id"], name=name, ondelete="CASCADE")


def upgrade() -> None:
    """Create every table of the study database."""
    op.create_table(
        "study",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("slug", sa.String(length=64), nullable=False),
        sa.Column("title", sa.String(length=200), nullable=False),
        sa.Column("definition_yaml", sa.Text(), nullable=False),
        sa.Column("definition_sha256", sa.String(length=64), nullable=False),
        _timestamp("created_at"),
        sa.Column("archived", sa.Boolean(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_study")),
        sa.UniqueConstraint("slug", name=op.f("uq_study_slug")),
    )
    op.create_table(
        "participant",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=False),
        sa.Column("token", sa.String(length=64), nullable=False),
        sa.Column("seat_index", sa.Integer(), nullable=False),
        sa.Column("condition_order", sa.JSON(), nullable=True),
        sa.Column("prolific_pid", sa.String(length=64), nullable=True),
        sa.Column("prolific_study_id", sa.String(length=64), nullable=True),
        sa.Column("prolific_session_id", sa.String(length=64), nullable=True),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("phase", sa.String(length=32), nullable=False),
        sa.Column("step_index", sa.Integer(), nullable=False),
        _timestamp("created_at"),
        _timestamp("last_seen_at"),
        _timestamp("completed_at", nullable=True),
        sa.CheckConstraint(
            "status IN ('active', 'completed', 'abandoned', 'withdrawn')", name=op.f("ck_participant_status")
        ),
        sa.ForeignKeyConstraint(["study_id"], ["study.id"], name=op.f("fk_participant_study_id_study")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_participant")),
        sa.UniqueConstraint("study_id", "prolific_pid", name=op.f("uq_participant_study_id_prolific_pid")),
        sa.UniqueConstraint("token", name=op.f("uq_participant_token")),
        sqlite_autoincrement=True,
    )
    op.create_index(op.f("ix_participant_study_id_status"), "participant", ["study_id", "status"])

    op.create_table(
        "seat",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=False),
        sa.Column("seat_index", sa.Integer(), nullable=False),
        sa.Column("cell", sa.Integer(), nullable=False),
        sa.Column("participant_id", sa.Integer(), nullable=True),
        sa.Column("status", sa.String(length=16), nullable=False),
        _timestamp("updated_at"),
        sa.CheckConstraint("status IN ('open', 'taken', 'completed')", name=op.f("ck_seat_status")),
        sa.CheckConstraint("seat_index >= 0 AND cell >= 0", name=op.f("ck_seat_non_negative")),
        sa.ForeignKeyConstraint(
            ["participant_id"],
            ["participant.id"],
            name=op.f("fk_seat_participant_id_participant"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(["study_id"], ["study.id"], name=op.f("fk_seat_study_id_study"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_seat")),
        sa.UniqueConstraint("participant_id", name=op.f("uq_seat_participant_id")),
        sa.UniqueConstraint("study_id", "seat_index", name=op.f("uq_seat_study_id_seat_index")),
    )
    op.create_index(op.f("ix_seat_study_id_status_seat_index"), "seat", ["study_id", "status", "seat_index"])

    op.create_table(
        "trial",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("participant_id", sa.Integer(), nullable=False),
        sa.Column("plan_index", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("condition", sa.String(length=32), nullable=True),
        sa.Column("block", sa.Integer(), nullable=True),
        sa.Column("layout", sa.JSON(), nullable=False),
        _timestamp("started_at"),
        _timestamp("ended_at", nullable=True),
        sa.Column("outcome", sa.String(length=32), nullable=True),
        sa.Column("last_step", sa.Integer(), nullable=True),
        sa.CheckConstraint("kind IN ('familiarisation', 'prediction', 'teleop')", name=op.f("ck_trial_kind")),
        _participant_fk("trial"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_trial")),
        sa.UniqueConstraint(
            "participant_id", "plan_index", "kind", name=op.f("uq_trial_participant_id_plan_index_kind")
        ),
        sqlite_autoincrement=True,
    )
    op.create_table(
        "step",
        sa.Column("id", BIG_ID, nullable=False),
        sa.Column("trial_id", sa.Integer(), nullable=False),
        sa.Column("t", sa.Integer(), nullable=False),
        _timestamp("at"),
        sa.Column("sim_time", sa.Double(), nullable=False),
        sa.Column("state", sa.JSON(), nullable=False),
        sa.Column("user_action", sa.JSON(), nullable=True),
        sa.Column("policy_action", sa.JSON(), nullable=True),
        sa.Column("executed_action", sa.JSON(), nullable=False),
        sa.Column("condition", sa.String(length=32), nullable=True),
        sa.Column("ood", sa.Boolean(), nullable=False),
        sa.Column("ood_score", sa.Double(), nullable=True),
        sa.Column("imagined_state", sa.JSON(), nullable=True),
        sa.Column("next_state", sa.JSON(), nullable=True),
        sa.ForeignKeyConstraint(["trial_id"], ["trial.id"], name=op.f("fk_step_trial_id_trial"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_step")),
        sa.UniqueConstraint("trial_id", "t", name=op.f("uq_step_trial_id_t")),
    )
    op.create_table(
        "prediction",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("participant_id", sa.Integer(), nullable=False),
        sa.Column("trial_id", sa.Integer(), nullable=True),
        sa.Column("condition", sa.String(length=32), nullable=True),
        sa.Column("state_shown", sa.JSON(), nullable=False),
        sa.Column("user_command", sa.JSON(), nullable=True),
        sa.Column("steps_ahead", sa.Integer(), nullable=False),
        sa.Column("clicked", sa.JSON(), nullable=True),
        sa.Column("true_outcome", sa.JSON(), nullable=True),
        sa.Column("error", sa.Double(), nullable=True),
        _timestamp("created_at"),
        _participant_fk("prediction"),
        sa.ForeignKeyConstraint(
            ["trial_id"], ["trial.id"], name=op.f("fk_prediction_trial_id_trial"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_prediction")),
    )
    op.create_index(op.f("ix_prediction_participant_id"), "prediction", ["participant_id"])
    op.create_index(op.f("ix_prediction_trial_id"), "prediction", ["trial_id"])

    op.create_table(
        "answer",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("participant_id", sa.Integer(), nullable=False),
        sa.Column("questionnaire", sa.String(length=64), nullable=False),
        sa.Column("condition", sa.String(length=32), nullable=True),
        sa.Column("item_id", sa.String(length=64), nullable=False),
        sa.Column("value_text", sa.Text(), nullable=True),
        sa.Column("value_number", sa.Double(), nullable=True),
        _timestamp("created_at"),
        _participant_fk("answer"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_answer")),
        sa.UniqueConstraint(
            "participant_id", "questionnaire", "item_id", name=op.f("uq_answer_participant_id_questionnaire_item_id")
        ),
    )
    op.create_table(
        "event",
        sa.Column("id", BIG_ID, nullable=False),
        sa.Column("participant_id", sa.Integer(), nullable=True),
        sa.Column("kind", sa.String(length=32), nullable=False),
        sa.Column("client_id", sa.String(length=64), nullable=True),
        sa.Column("detail", sa.JSON(), nullable=True),
        _timestamp("at"),
        _participant_fk("event"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_event")),
    )
    op.create_index(op.f("ix_event_kind_at"), "event", ["kind", "at"])
    op.create_index(op.f("ix_event_participant_id_at"), "event", ["participant_id", "at"])


def downgrade() -> None:
    """Drop every table (children first); this deletes all study data."""
    for table in ("event", "answer", "prediction", "step", "trial", "seat", "participant", "study"):
        op.drop_table(table)
