"""The database behind a participant's session: :class:`study.session.SessionStore` on SQLAlchemy.

Short transactions per call, steps through the batching :class:`RecordWriter`. Resuming a teleop
trial flushes the writer first, so the trial continues from the step that was last made durable.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from server.db import crud
from server.db.engine import begin_write
from server.db.models import Answer, Event, Participant, Prediction, Step, Trial, utcnow
from server.db.writer import RecordWriter
from study.answers import Answer as GivenAnswer
from study.plan import PlanPosition
from study.session import OpenTrial, SessionError


class DbSessionStore:
    def __init__(self, sessions: sessionmaker[Session], writer: RecordWriter) -> None:
        self.sessions = sessions
        self.steps = writer

    def save_position(self, participant_id: int, position: PlanPosition, *, finished: bool = False) -> None:
        with self.sessions() as s:
            begin_write(s)
            p = s.get(Participant, participant_id)
            if p is None:
                raise SessionError("this participant no longer exists (withdrawn)")
            p.phase, p.step_index, p.last_seen_at = position.phase, position.index, utcnow()
            s.commit()
            if finished:  # the seat is completed in the same transaction as the participant
                crud.complete_participant(session=s, participant=p)

    def open_trial(
        self,
        participant_id: int,
        plan_index: int,
        kind: str,
        condition: str | None,
        block: int | None,
        layout: dict[str, Any],
    ) -> OpenTrial:
        with self.sessions() as s:
            begin_write(s)  # before the read: SQLite cannot upgrade a reader once the writer thread commits
            found = self._find(s, participant_id, plan_index, kind)
            if found is None:
                row = Trial(
                    participant_id=participant_id,
                    plan_index=plan_index,
                    kind=kind,
                    condition=condition,
                    block=block,
                    layout=layout,
                )
                s.add(row)
                try:
                    s.commit()
                except IntegrityError:  # the same trial opened by a racing tab: use theirs
                    s.rollback()
                    found = self._find(s, participant_id, plan_index, kind)
                    assert found is not None
                else:
                    return OpenTrial(row.id)
            trial_id, outcome = found.id, found.outcome
        if kind == "prediction" and outcome is not None:
            with self.sessions() as s:
                clicked = s.scalars(select(Prediction.clicked).where(Prediction.trial_id == trial_id)).first()
            return OpenTrial(trial_id, outcome=outcome, clicked=clicked)
        if kind not in ("teleop", "practice"):
            return OpenTrial(trial_id, outcome=outcome)
        self.steps.flush()  # resume from what is durable, never from a step still in the buffer
        with self.sessions() as s:
            states = s.scalars(select(Step.next_state).where(Step.trial_id == trial_id).order_by(Step.t)).all()
        return OpenTrial(trial_id, np.array(states, dtype=float), outcome)

    @staticmethod
    def _find(s: Session, participant_id: int, plan_index: int, kind: str) -> Trial | None:
        return s.scalars(
            select(Trial).where(
                Trial.participant_id == participant_id, Trial.plan_index == plan_index, Trial.kind == kind
            )
        ).one_or_none()

    def close_trial(self, trial_id: int, outcome: str, *, steering_s: float | None = None) -> None:
        with self.sessions() as s:
            begin_write(s)
            row = s.get(Trial, trial_id)
            if row is not None:
                row.outcome, row.ended_at, row.steering_s = outcome, utcnow(), steering_s
            s.commit()

    def record_prediction(self, participant_id: int, trial_id: int, values: dict[str, Any]) -> None:
        with self.sessions() as s:
            begin_write(s)
            s.add(Prediction(participant_id=participant_id, trial_id=trial_id, **values))
            s.commit()

    def record_answers(
        self, participant_id: int, questionnaire: str, condition: str | None, answers: Sequence[GivenAnswer]
    ) -> None:
        with self.sessions() as s:
            begin_write(s)
            s.add_all(
                Answer(
                    participant_id=participant_id,
                    questionnaire=questionnaire,
                    condition=condition,
                    item_id=a.item_id,
                    value_text=a.value_text,
                    value_number=a.value_number,
                )
                for a in answers
            )
            try:
                s.commit()
            except IntegrityError:
                s.rollback()
                raise SessionError(f"questionnaire {questionnaire!r} was already answered") from None

    def record_event(
        self, kind: str, participant_id: int | None = None, client_id: str | None = None, **detail: Any
    ) -> None:
        with self.sessions() as s:
            begin_write(s)
            s.add(Event(kind=kind, participant_id=participant_id, client_id=client_id, detail=detail or None))
            s.commit()


def watched_episodes(s: Session, participant_id: int) -> list[int]:
    """The rollouts a participant has watched, in order: their D, restored on resume."""
    layouts = s.scalars(
        select(Trial.layout)
        .where(Trial.participant_id == participant_id, Trial.kind == "familiarisation", Trial.outcome == "watched")
        .order_by(Trial.plan_index)
    ).all()
    return [int(layout["episode"]) for layout in layouts]
