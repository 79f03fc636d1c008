"""A study's progress for the console, from the database (so it covers every instance): seats and Latin-square
cells, every participant's place, condition block, time in study and last activity, dropouts and withdrawals.

*Last activity* is the newest of what a participant's moving on leaves in the log: their consent (the row), a trial
started or ended, a prediction, an answer. *Connected* is a scene open (their last connect has no disconnect after
it) or a page that polled within ``ONLINE_S``. A connected participant whose last activity is older than
``IODA_CONSOLE_STUCK_AFTER_S`` is *stuck*.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from analysis.tables import Plans
from server.db import crud
from server.db.models import Answer, Event, Participant, Prediction, Study, Trial, utcnow
from server.platform import Platform, PlatformError
from study.design import condition_order, square_size

ONLINE_S = 150.0
"""A page polls every 5 s and records it at most every 60 s: silent for longer than this, it is closed."""


def _latest(s: Session, ids: list[int], *columns: Any) -> dict[int, dt.datetime]:
    out: dict[int, dt.datetime] = {}
    for column in columns:
        owner = column.class_.participant_id
        for pid, at in s.execute(select(owner, func.max(column)).where(owner.in_(ids)).group_by(owner)):
            if at is not None:
                at = at if at.tzinfo else at.replace(tzinfo=dt.UTC)
                out[pid] = max(out.get(pid, at), at)
    return out


def _scene_open(s: Session, ids: list[int]) -> set[int]:
    newest = (
        select(func.max(Event.id))
        .where(Event.participant_id.in_(ids), Event.kind.in_(("connect", "disconnect")))
        .group_by(Event.participant_id)
    )
    return set(s.scalars(select(Event.participant_id).where(Event.id.in_(newest), Event.kind == "connect")))


def _anonymous(s: Session, kind: str, study_id: int) -> int:
    details = s.scalars(select(Event.detail).where(Event.kind == kind, Event.participant_id.is_(None)))
    return sum(1 for d in details if (d or {}).get("study_id") == study_id)


def study_row(s: Session, slug: str) -> Study:
    row = crud.get_study_by_slug(session=s, slug=slug)
    if row is None:
        raise PlatformError(f"no study {slug!r}", 404)
    return row


def progress(platform: Platform, slug: str, stuck_after_s: float) -> dict[str, Any]:
    """Everything the progress page shows, as JSON-ready data."""
    now = utcnow()
    here = {e.session.participant.id for e in platform.live_sessions() if e.client_id is not None}
    with platform.sessions() as s:
        study = study_row(s, slug)
        plans = Plans(study.definition_yaml)
        definition = plans.definition
        n_rows = square_size(len(definition.conditions)) if definition else 1
        cells = crud.cell_counts(session=s, study=study, n_rows=n_rows)
        people = list(s.scalars(select(Participant).where(Participant.study_id == study.id).order_by(Participant.id)))
        ids = [p.id for p in people]
        active = _latest(s, ids, Trial.started_at, Trial.ended_at, Prediction.created_at, Answer.created_at)
        scene = _scene_open(s, ids) | here
        withdrawn = _anonymous(s, "withdraw", study.id)
        declined = _anonymous(s, "declined", study.id)
        blocks = len(definition.conditions) if definition else None
        rows = []
        for p in people:
            step, share = plans.position(p)
            last = max(active.get(p.id, p.created_at), p.created_at)
            seen = (now - p.last_seen_at).total_seconds()
            connected = p.status == "active" and (p.id in scene or seen < ONLINE_S)
            idle = (now - last).total_seconds()
            ended = p.completed_at or (p.last_seen_at if p.status != "active" else now)
            rows.append(
                {
                    "id": p.id,
                    "preview": p.preview,
                    "status": p.status,
                    "phase": p.phase,
                    "step": step.progress if step else p.phase,
                    "progress": share,
                    "cell": None if p.preview else p.seat_index % n_rows,
                    "condition": step.condition if step else None,
                    "block": None if step is None or step.block is None else step.block + 1,
                    "blocks": blocks,
                    "order": list(plans.order(p) or ()),
                    "prolific_pid": p.prolific_pid,
                    "in_study_s": max(0.0, (ended - p.created_at).total_seconds()),
                    "last_activity_at": last.isoformat(),
                    "idle_s": idle,
                    "scene": p.id in scene,
                    "connected": connected,
                    "stuck": connected and p.phase != "done" and idle >= stuck_after_s,
                }
            )
    counted = [r for r in rows if not r["preview"]]
    statuses = {k: sum(r["status"] == k for r in counted) for k in ("active", "completed", "abandoned")}
    return {
        "slug": study.slug,
        "title": study.title,
        "paused": study.recruitment_paused,
        "stuck_after_s": stuck_after_s,
        "cells": [
            {
                "cell": c.cell,
                "order": list(condition_order(definition, c.cell)) if definition else [],
                "open": c.open,
                "taken": c.taken,
                "completed": c.completed,
            }
            for c in cells.values()
        ],
        "counts": statuses | {"withdrawn": withdrawn, "declined": declined, "previews": len(rows) - len(counted)},
        "participants": rows,
        "at": now.isoformat(),
    }
