"""A small simulated study in a database of each backend, shared by the analysis tests of a module.

Six scripted participants (one full Williams square of the three conditions) walk the short study.
Two effects are built in, with known directions:

- the controllers': on the return-first policy the naive condition cannot reach a subgoal outside
  the workspace (Figure 1 (c)), IODA can;
- the scripted participants': under always-project they click their predictions with far more
  noise and steer with a long lag and strong tremor (``ScriptedParticipantConfig.by_condition``), so
  always-project is worse than IODA on prediction error, success, time and path length. Without this
  the two are level on success and always-project has the smaller prediction error.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from server.headless import simulate_study
from tests.server.conftest import BACKENDS, isolated_postgres_url

SHORT_STUDY = Path(__file__).with_name("short_study.yaml")
SLUG = "short-steering"
PARTICIPANTS = 6
WORSE_UNDER_ALWAYS_PROJECT = {"always-project": {"click_noise": 0.4, "lag_steps": 12, "tremor_std": 0.6}}


@dataclass(frozen=True)
class Simulated:
    backend: str
    url: str


def _urls(backend: str, folder: Path) -> Iterator[str]:
    if backend == "sqlite":
        yield f"sqlite:///{folder}/study.sqlite3"
    else:
        yield from isolated_postgres_url()


@pytest.fixture(scope="module", params=BACKENDS)
def simulated(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Simulated]:
    """The short study run by six scripted participants, on SQLite and on PostgreSQL."""
    urls = _urls(request.param, tmp_path_factory.mktemp("simulated"))
    url = next(urls)
    simulate_study(url, SHORT_STUDY.read_text(), PARTICIPANTS, seed=0, by_condition=WORSE_UNDER_ALWAYS_PROJECT)
    yield Simulated(request.param, url)
    next(urls, None)  # drops the PostgreSQL schema
