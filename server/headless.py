"""``ioda simulate-study``: scripted participants through the real platform path and database.

Each participant joins (a seat is assigned in the database), then walks the same session the
browser would, through the same store and batching writer, so the rows are the browser's rows.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from server.db.engine import make_engine
from server.db.migrate import upgrade
from server.db.writer import RecordWriter
from server.platform import Platform
from study.headless import ScriptedParticipantConfig, run_participant

DEMO_STUDY = Path(__file__).resolve().parents[1] / "frontend_assets" / "studies" / "demo.yaml"
WATERING_STUDY = DEMO_STUDY.parent / "watering.yaml"
SERVED_BY_DEFAULT = (DEMO_STUDY, WATERING_STUDY)
"""What ``ioda serve`` (and ``scripts/run.sh``) serves without ``--study``: the two planned studies."""


@dataclass(frozen=True)
class SimulatedStudy:
    slug: str
    participants: int
    seconds: float
    steps_written: int


def study_source(study: str) -> str:
    """A study argument is a YAML file, or the slug of a shipped study in ``frontend_assets/studies``."""
    path = Path(study)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.exists():
            raise FileNotFoundError(f"no study file {study}")
        return path.read_text()
    shipped = DEMO_STUDY.parent / f"{study}.yaml"
    if shipped.exists():
        return shipped.read_text()
    for candidate in DEMO_STUDY.parent.glob("*.yaml"):
        if f"slug: {study}\n" in candidate.read_text():
            return candidate.read_text()
    raise FileNotFoundError(f"no study file or shipped study named {study!r}")


def study_slug(study: str) -> str | None:
    """The slug that ``study`` names as :func:`study_source` reads it (``demo`` -> ``steering-demo``), or None
    when it names no file or shipped study (it may still be a slug in a database)."""
    from study.definition import StudyDefinitionError, load_study

    try:
        return load_study(study_source(study)).slug
    except (FileNotFoundError, StudyDefinitionError):
        return None


def simulate_study(
    url: str,
    source: str,
    participants: int,
    seed: int = 0,
    by_condition: Mapping[str, Mapping[str, float]] | None = None,
) -> SimulatedStudy:
    """Run ``participants`` scripted participants; ``by_condition`` overrides their behaviour per condition
    (see :class:`study.headless.ScriptedParticipantConfig`)."""
    upgrade(url)
    engine = make_engine(url)
    writer = RecordWriter(engine)
    try:
        platform = Platform(engine, writer)
        runtime = platform.install_study(source)
        started = time.perf_counter()
        for i in range(participants):
            row = platform.join(runtime.definition.slug)
            with platform.live(row.token) as live:
                config = ScriptedParticipantConfig(seed=seed * 100_003 + i, by_condition=by_condition or {})
                run_participant(live.session, config)
            platform.forget(row.id)
        writer.flush()
        seconds = time.perf_counter() - started
    finally:
        writer.close()
        engine.dispose()
    return SimulatedStudy(runtime.definition.slug, participants, seconds, writer.stats().written)
