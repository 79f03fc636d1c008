"""Shared study fixtures: a small valid definition as plain data, and the shipped demo."""

from __future__ import annotations

import copy
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

DEMO = Path(__file__).resolve().parents[2] / "frontend_assets" / "studies" / "demo.yaml"

MINIMAL: dict[str, Any] = {
    "slug": "tiny-study",
    "title": "Tiny",
    "conditions": ["naive", "ioda"],
    "policy_variant": "exit-penalty",
    "predictions": [
        {"start": [1.3, -0.3], "goal": [0.0, 0.7], "user_command": {"x": 0.0}},
        {"start": [0.0, -0.5], "goal": [0.0, 0.5], "user_command": {"x": 1.0}, "condition": "ioda"},
    ],
    "teleop": {
        "trials": [
            {"start": [-0.4, -0.8], "goal": [0.2, 0.8], "subgoals": [[-1.35, 0.4]]},
            {"start": [0.5, -0.8], "goal": [-0.2, 0.8], "subgoals": [[1.35, 0.3]]},
            {"start": [0.0, -0.8], "goal": [0.0, 0.8]},
        ]
    },
    "questionnaires": {
        "after_block": [
            {"kind": "likert", "id": "predictable", "prompt": "It did what I expected.", "points": 7},
            {"kind": "nasa_tlx"},
        ],
        "final": [{"kind": "text", "id": "comments", "prompt": "Anything else?", "max_length": 500}],
    },
    "consent": "You agree.",
    "instructions": {"familiarisation": "Watch.", "prediction": "Guess.", "teleop": "Steer."},
    "completion": {"code": "ABC123"},
}

DELETE = "<delete>"
"""Pass as the value to :func:`edit` to remove the field."""


def _edit(data: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    """A deep copy of ``data`` with the field at ``path`` (``teleop.trials[2].goal``) set or deleted."""
    out = copy.deepcopy(data)
    parts: list[str | int] = [int(p) if p.isdigit() else p for p in re.findall(r"[^.\[\]]+", path)]
    node: Any = out
    for part in parts[:-1]:
        node = node[part]
    if value == DELETE:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value
    return out


# Tests get these through fixtures, never `from conftest import`, so the layout needs no __init__.py.
@pytest.fixture
def minimal() -> dict[str, Any]:
    """A fresh copy of the minimal valid study data."""
    return copy.deepcopy(MINIMAL)


@pytest.fixture
def edit() -> Callable[[dict[str, Any], str, Any], dict[str, Any]]:
    """``edit(data, path, value)``: a copy with one field set, or removed when ``value == "<delete>"``."""
    return _edit


@pytest.fixture
def demo_path() -> Path:
    """The shipped demo study."""
    return DEMO
