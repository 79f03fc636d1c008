"""Counterbalancing: a balanced Latin square over the study's conditions, and seat assignment.

Each participant gets a *seat*, an integer from 0, and seat ``i`` runs the conditions in row
``i % rows`` of a Williams design. Seats are handed out in order of arrival. A seat whose
participant abandons the study (withdraws, or is timed out by the server) is offered again to the
next arrival, so the completed seats stay a near-contiguous block ``0..m-1`` and every full square
of completed participants is exactly balanced, whatever the dropouts. The database keeps the seats
(and must hand them out inside one transaction); :func:`next_seat` is the pure rule it applies.

Participants never see condition names: :func:`blind_labels` names the conditions "Robot A",
"Robot B", ... in the participant's own presentation order, so the first block is always "Robot A"
and a label says nothing about which condition it is.
"""

from __future__ import annotations

import string
from collections.abc import Sequence
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    from study.definition import Condition, StudyDefinition

T = TypeVar("T")


def williams_rows(n: int) -> tuple[tuple[int, ...], ...]:
    """The rows of a Williams design on ``0..n-1``.

    Every value appears once per position in each block of ``n`` rows, and every ordered pair of
    distinct values appears equally often as neighbours over the whole square: ``n`` rows for even
    ``n``; for odd ``n`` the ``n`` cyclic rows followed by their reverses, ``2n`` rows. ``n == 1`` is
    the single row ``(0,)``, since its reverse would only repeat it.

    Raises:
        ValueError: ``n < 1``.
    """
    if n < 1:
        raise ValueError(f"a Latin square needs at least one condition, got {n}")
    # first row 0, 1, n-1, 2, n-2, ...: consecutive differences are all distinct mod n
    first = [0]
    low, high = 1, n - 1
    while len(first) < n:
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    rows = [tuple((v + shift) % n for v in first) for shift in range(n)]
    if n % 2 == 1 and n > 1:
        rows += [row[::-1] for row in rows]
    return tuple(rows)


def latin_square(conditions: Sequence[T]) -> tuple[tuple[T, ...], ...]:
    """The balanced Latin square (Williams design) of ``conditions``, one presentation order per row.

    Raises:
        ValueError: ``conditions`` is empty or has duplicates.
    """
    if len(set(conditions)) != len(conditions):
        raise ValueError(f"conditions must be distinct, got {list(conditions)}")
    return tuple(tuple(conditions[i] for i in row) for row in williams_rows(len(conditions)))


def square_size(n_conditions: int) -> int:
    """Rows in the square: how many seats make one fully balanced set of participants."""
    return len(williams_rows(n_conditions))


def cell(conditions: Sequence[T], seat: int) -> int:
    """The row (counterbalancing cell) that ``seat`` takes."""
    if seat < 0:
        raise ValueError(f"seat indices start at 0, got {seat}")
    return seat % square_size(len(conditions))


def order_for_seat(conditions: Sequence[T], seat: int) -> list[T]:
    """The presentation order of ``conditions`` for the participant in ``seat``."""
    return list(latin_square(conditions)[cell(conditions, seat)])


def condition_order(definition: StudyDefinition, seat_index: int) -> list[Condition]:
    """The order of the study's condition blocks for the participant in ``seat_index``."""
    return order_for_seat(definition.conditions, seat_index)


def labels_for_order(order: Sequence[T]) -> dict[T, str]:
    """Blind labels by presentation position: the first condition shown is "Robot A", and so on.

    Raises:
        ValueError: more conditions than letters, or duplicates.
    """
    if len(order) > len(string.ascii_uppercase) or len(set(order)) != len(order):
        raise ValueError(f"need at most 26 distinct conditions, got {list(order)}")
    return {c: f"Robot {letter}" for c, letter in zip(order, string.ascii_uppercase, strict=False)}


def blind_labels(conditions: Sequence[T], seat: int) -> dict[T, str]:
    """Condition -> blind label for the participant in ``seat``, following their presentation order."""
    return labels_for_order(order_for_seat(conditions, seat))


def next_seat(taken: set[int], abandoned: set[int]) -> int:
    """The seat to give the next arrival: the lowest index that is free or abandoned.

    Args:
        taken: seats held by a participant, active or completed (abandoned ones may be included).
        abandoned: seats whose participant dropped out; they are offered again before new ones.
    """
    occupied = taken - abandoned
    seat = 0
    while seat in occupied:
        seat += 1
    return seat
