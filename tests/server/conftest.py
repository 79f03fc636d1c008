"""Database fixtures: each test runs on SQLite (a file in tmp_path) and on PostgreSQL (a schema of its own).

PostgreSQL comes from `IODA_TEST_POSTGRES_URL`, else the local server scripts/test.sh uses; its tests skip, saying
why in the summary, only when that server does not answer.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, create_engine
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import NullPool

from server.db.crud import create_participant, create_study
from server.db.engine import make_engine, normalise_url, safe_url, session_factory
from server.db.migrate import upgrade
from server.db.models import Study, Trial
from server.settings import Settings

PG_ENV = "IODA_TEST_POSTGRES_URL"
PG_LOCAL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
"""The server scripts/test.sh (and CI) uses, tried when the variable is unset: PostgreSQL is never skipped silently."""
N_ROWS = 4
_unreachable: dict[str, str | None] = {}  # base URL -> why it cannot be used (None: it answers)

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres),
]


def postgres_base_url() -> str:
    """Return the PostgreSQL test URL, or skip the test with the reason."""
    base = os.environ.get(PG_ENV, "").strip() or PG_LOCAL
    if base not in _unreachable:
        probe = create_engine(normalise_url(base), poolclass=NullPool, connect_args={"connect_timeout": 3})
        try:
            with probe.connect() as conn:
                conn.exec_driver_sql("SELECT 1")
            _unreachable[base] = None
        except Exception as exc:  # any failure means "not available here", which is a skip, not an error
            _unreachable[base] = str(getattr(exc, "orig", exc)).strip().splitlines()[0]
        finally:
            probe.dispose()
    reason = _unreachable[base]
    if reason is not None:
        pytest.skip(f"PostgreSQL at {safe_url(base)} is unreachable ({reason}; set {PG_ENV}): PostgreSQL test skipped")
    return base


def isolated_postgres_url() -> Iterator[str]:
    """Yield a URL whose connections live in a fresh schema, dropped afterwards."""
    base = postgres_base_url()
    schema = f"ioda_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(normalise_url(base), poolclass=NullPool, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.exec_driver_sql(f'CREATE SCHEMA "{schema}"')
    url = normalise_url(base).update_query_dict({"options": f"-csearch_path={schema}"})
    try:
        yield url.render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.exec_driver_sql(f'DROP SCHEMA "{schema}" CASCADE')
        admin.dispose()


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path: os.PathLike[str]) -> Iterator[str]:
    """An empty database of each backend."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path}/ioda-test.sqlite3"
    else:
        yield from isolated_postgres_url()


@pytest.fixture
def postgres_url() -> Iterator[str]:
    """An empty PostgreSQL schema, for tests that are about PostgreSQL only."""
    yield from isolated_postgres_url()


@pytest.fixture
def engine(db_url: str) -> Iterator[Engine]:
    """An engine on a database migrated to head (through Alembic, as in production)."""
    upgrade(db_url)
    eng = make_engine(db_url)
    yield eng
    eng.dispose()


@pytest.fixture
def sessions(engine: Engine) -> sessionmaker[Session]:
    """The session factory of the migrated database."""
    return session_factory(engine)


@pytest.fixture
def study(sessions: sessionmaker[Session]) -> Study:
    """A stored study."""
    with sessions() as session:
        return create_study(
            session=session, slug="demo", title="Demo study", definition_yaml="slug: demo\n", sha256="0" * 64
        )


@pytest.fixture
def trial_ids(sessions: sessionmaker[Session], study: Study) -> list[int]:
    """Two teleop trials of one participant, for step records to point at."""
    with sessions() as session:
        participant = create_participant(session=session, study=study, n_rows=N_ROWS)
        trials = [
            Trial(participant_id=participant.id, plan_index=i, kind="teleop", condition="ioda", layout={"i": i})
            for i in range(2)
        ]
        session.add_all(trials)
        session.commit()
        return [trial.id for trial in trials]


# -- the app ------------------------------------------------------------------------------------
ADMIN_TOKEN = "test-admin-token-0123456789abcdef"
DEMO_STUDY = Path(__file__).resolve().parents[2] / "frontend_assets" / "studies" / "demo.yaml"


@pytest.fixture
def app_settings(db_url: str) -> Settings:
    """Settings for an app on each backend, with a real (non-default) admin token."""
    return Settings(database_url=db_url, admin_token=ADMIN_TOKEN, dev=False)


@pytest.fixture
def client(app_settings: Settings) -> Iterator[TestClient]:
    """The app with the demo study, without the viser scene server (API tests need no browser)."""
    from server.app import create_app

    with TestClient(create_app(app_settings, [DEMO_STUDY.read_text()], scene=False)) as c:
        yield c


@pytest.fixture
def admin_headers() -> dict[str, str]:
    return {"Authorization": f"Bearer {ADMIN_TOKEN}"}
