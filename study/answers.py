"""Questionnaire answers, checked against the questionnaire's items."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from study.definition import TLX_MAX, TLX_MIN, TLX_STEP, LikertItem, Question, TextItem, TlxSubscale
from study.text import TextError, check_text


class AnswerError(ValueError):
    """An answer that does not fit its item; the message names the item."""


@dataclass(frozen=True)
class Answer:
    item_id: str
    value_text: str | None
    value_number: float | None


def check_answers(questions: Sequence[Question], given: Mapping[str, object]) -> list[Answer]:
    """One :class:`Answer` per question, or :class:`AnswerError` for the first problem found."""
    known = {q.id for q in questions}
    extra = sorted(set(given) - known)
    if extra:
        raise AnswerError(f"unknown questionnaire item {extra[0]!r}")
    out: list[Answer] = []
    for q in questions:
        value = given.get(q.id)
        if isinstance(q, TextItem):
            text = "" if value is None else str(value)
            try:
                check_text(text, q.id)
            except TextError as exc:
                raise AnswerError(str(exc)) from None
            if len(text) > q.max_length:
                raise AnswerError(f"{q.id}: answer is {len(text)} characters, at most {q.max_length} allowed")
            out.append(Answer(q.id, text, None))
            continue
        if value is None or value == "":
            raise AnswerError(f"{q.id}: an answer is required")
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise AnswerError(f"{q.id}: expected a number, got {value!r}") from None
        if not math.isfinite(number):
            raise AnswerError(f"{q.id}: expected a finite number, got {value!r}")
        if isinstance(q, LikertItem):
            if number != int(number) or not 1 <= number <= q.points:
                raise AnswerError(f"{q.id}: expected a whole number from 1 to {q.points}, got {value!r}")
        elif isinstance(q, TlxSubscale) and (not TLX_MIN <= number <= TLX_MAX or number % TLX_STEP):
            raise AnswerError(f"{q.id}: expected {TLX_MIN}-{TLX_MAX} in steps of {TLX_STEP}, got {value!r}")
        out.append(Answer(q.id, None, number))
    return out
