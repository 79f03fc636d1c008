"""Counterbalancing: Williams squares are balanced, labels are blind, seats stay balanced over dropouts."""

from __future__ import annotations

import random
import string
from collections import Counter
from typing import Any

import pytest

from study.definition import CONDITIONS, load_study
from study.design import (
    blind_labels,
    cell,
    condition_order,
    labels_for_order,
    latin_square,
    next_seat,
    order_for_seat,
    square_size,
    williams_rows,
)

SIZES = [1, 2, 3, 4, 5]


def _names(n: int) -> list[str]:
    return [f"c{i}" for i in range(n)]


@pytest.mark.parametrize("n", SIZES)
def test_square_size(n: int) -> None:
    expected = 1 if n == 1 else n if n % 2 == 0 else 2 * n
    assert square_size(n) == len(latin_square(_names(n))) == expected


@pytest.mark.parametrize("n", SIZES)
def test_rows_are_permutations(n: int) -> None:
    for row in latin_square(_names(n)):
        assert sorted(row) == _names(n)


@pytest.mark.parametrize("n", SIZES)
def test_each_condition_once_per_position_per_square(n: int) -> None:
    rows = latin_square(_names(n))
    # odd n: both halves (the cyclic rows and their reverses) are Latin squares on their own
    for start in range(0, len(rows), n):
        for position in range(n):
            assert sorted(row[position] for row in rows[start : start + n]) == _names(n)


@pytest.mark.parametrize("n", SIZES)
def test_adjacent_ordered_pairs_balanced(n: int) -> None:
    rows = latin_square(_names(n))
    pairs = Counter((row[i], row[i + 1]) for row in rows for i in range(n - 1))
    if n == 1:
        assert not pairs
        return
    assert len(pairs) == n * (n - 1)  # every ordered pair of distinct conditions occurs ...
    assert len(set(pairs.values())) == 1  # ... equally often
    assert next(iter(pairs.values())) == len(rows) // n


@pytest.mark.parametrize("bad", [[], ["a", "a"], ["a", "b", "a"]])
def test_latin_square_rejects(bad: list[str]) -> None:
    with pytest.raises(ValueError, match="condition"):
        latin_square(bad)


def test_williams_rows_rejects_zero() -> None:
    with pytest.raises(ValueError):
        williams_rows(0)


def test_known_square_for_four() -> None:
    assert williams_rows(4) == ((0, 1, 3, 2), (1, 2, 0, 3), (2, 3, 1, 0), (3, 0, 2, 1))


@pytest.mark.parametrize("seat", range(14))
def test_condition_order_follows_seat(demo_path: Any, seat: int) -> None:
    study = load_study(demo_path)
    rows = latin_square(study.conditions)
    assert condition_order(study, seat) == list(rows[seat % len(rows)])
    assert cell(study.conditions, seat) == seat % 6
    assert condition_order(study, seat) == condition_order(study, seat + len(rows))


def test_negative_seat_rejected() -> None:
    with pytest.raises(ValueError, match="seat"):
        order_for_seat(CONDITIONS, -1)


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("seat", range(12))
def test_blind_labels_follow_presentation_order(n: int, seat: int) -> None:
    names = _names(n)
    labels = blind_labels(names, seat)
    order = order_for_seat(names, seat)
    assert set(labels) == set(names)
    assert [labels[c] for c in order] == [f"Robot {string.ascii_uppercase[i]}" for i in range(n)]
    assert labels[order[0]] == "Robot A"


def test_blind_labels_hide_conditions() -> None:
    """Over the square every condition is "Robot A" for someone: a label tells nothing about the condition."""
    seen: dict[str, set[str]] = {c: set() for c in CONDITIONS}
    for seat in range(square_size(len(CONDITIONS))):
        for condition, label in blind_labels(CONDITIONS, seat).items():
            seen[condition].add(label)
            assert not any(part in label.lower() for part in ("naive", "ioda", "project"))
    assert all(labels == {"Robot A", "Robot B", "Robot C"} for labels in seen.values())


def test_labels_for_order_rejects_duplicates() -> None:
    with pytest.raises(ValueError):
        labels_for_order(["a", "a"])


@pytest.mark.parametrize(
    ("taken", "abandoned", "expected"),
    [
        (set(), set(), 0),
        ({0, 1, 2}, set(), 3),
        ({0, 2}, set(), 1),
        ({0, 1, 2}, {1}, 1),
        ({0, 1, 2}, {2, 1}, 1),
        ({0, 1}, {5}, 2),  # an abandoned seat never given out yet does not skip the queue
        ({0, 1, 2, 3}, {3}, 3),
    ],
)
def test_next_seat(taken: set[int], abandoned: set[int], expected: int) -> None:
    assert next_seat(taken, abandoned) == expected


def _spread(seats: set[int], n_conditions: int) -> int:
    rows = square_size(n_conditions)
    counts = Counter(seat % rows for seat in seats)
    return max(counts.get(r, 0) for r in range(rows)) - min(counts.get(r, 0) for r in range(rows))


@pytest.mark.parametrize("n", [2, 3, 4])
@pytest.mark.parametrize("seed", range(8))
def test_sequential_arrivals_with_dropouts_stay_balanced(n: int, seed: int) -> None:
    """60 arrivals, one at a time; each drops out with probability 0.3 and their seat is offered again."""
    rng = random.Random(seed)
    taken: set[int] = set()
    abandoned: set[int] = set()
    completed: set[int] = set()
    for _ in range(60):
        seat = next_seat(taken, abandoned)
        abandoned.discard(seat)
        taken.add(seat)
        if rng.random() < 0.3:
            abandoned.add(seat)
        else:
            completed.add(seat)
        assert completed == set(range(len(completed)))
        assert _spread(completed, n) <= 1


@pytest.mark.parametrize("n", [2, 3, 4, 5])
@pytest.mark.parametrize("seed", range(8))
def test_concurrent_arrivals_with_dropouts_stay_balanced(n: int, seed: int) -> None:
    """Up to 6 participants at once, finishing or dropping out in random order.

    Recruitment goes on after 60 arrivals only while an abandoned seat is open, as an experimenter
    tops up a study; completed cells then differ by at most one.
    """
    rng = random.Random(seed)
    taken: set[int] = set()
    abandoned: set[int] = set()
    active: set[int] = set()
    completed: set[int] = set()
    arrivals = 0
    while True:
        recruiting = arrivals < 60 or bool(abandoned)
        if recruiting and len(active) < 6 and (not active or rng.random() < 0.5):
            seat = next_seat(taken, abandoned)
            assert seat not in active and seat not in completed
            abandoned.discard(seat)
            taken.add(seat)
            active.add(seat)
            arrivals += 1
        elif active:
            seat = rng.choice(sorted(active))
            active.remove(seat)
            (abandoned if rng.random() < 0.3 else completed).add(seat)
        else:
            break
        # whatever happens, the seats in use are the lowest ones: a dropout only ever opens a hole to refill
        assert taken == set(range(len(taken)))
    assert arrivals >= 60
    assert completed == set(range(len(completed)))
    assert _spread(completed, n) <= 1
