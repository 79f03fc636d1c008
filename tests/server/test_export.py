"""The tidy export tables and the zip, read straight from the database after scripted participants."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from sqlalchemy import Engine, func, select

from server import export
from server.db.engine import make_engine
from server.db.migrate import upgrade
from server.db.models import Answer, Prediction, Step, Trial
from server.db.writer import RecordWriter
from server.platform import Platform
from study.definition import load_study
from study.headless import ScriptedParticipantConfig, run_participant
from tests.server.conftest import BACKENDS, DEMO_STUDY, isolated_postgres_url

SLUG = "steering-demo"


@dataclass
class Ran:
    platform: Platform
    study_id: int
    participants: list[int]


@pytest.fixture
def platform(engine: Engine) -> Iterator[Platform]:
    writer = RecordWriter(engine)
    try:
        yield Platform(engine, writer)
    finally:
        writer.close()


@pytest.fixture(scope="module", params=BACKENDS)
def ran(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Ran]:
    """The demo study with two scripted participants run to the end and one who only joined.

    Module-scoped (one run per backend), so the tests that use it must only read.
    """
    if request.param == "sqlite":
        schemas = None
        url = f"sqlite:///{tmp_path_factory.mktemp('export')}/ioda-test.sqlite3"
    else:
        schemas = isolated_postgres_url()
        url = next(schemas)
    upgrade(url)
    engine = make_engine(url)
    writer = RecordWriter(engine)
    try:
        yield _run(Platform(engine, writer))
    finally:
        writer.close()
        engine.dispose()
        if schemas is not None:
            next(schemas, None)  # drops the schema


def _run(platform: Platform) -> Ran:
    study = platform.install_study(DEMO_STUDY.read_text())
    ids = []
    for i in range(2):
        row = platform.join(SLUG)
        with platform.live(row.token) as live:
            run_participant(live.session, ScriptedParticipantConfig(seed=i))
        ids.append(row.id)
    ids.append(platform.join(SLUG).id)
    platform.writer.flush()
    return Ran(platform, study.id, ids)


def _tables(ran: Ran) -> dict[str, pd.DataFrame]:
    with ran.platform.sessions() as s:
        export.snapshot(s)
        return export.tables(s, ran.study_id)


def _zip(ran: Ran, chunk_size: int = 20_000) -> zipfile.ZipFile:
    buffer = io.BytesIO()
    with ran.platform.sessions() as s:
        export.snapshot(s)
        export.export_study(s, ran.study_id, buffer, chunk_size=chunk_size)
    return zipfile.ZipFile(io.BytesIO(buffer.getvalue()))


def test_tables_have_their_columns_and_one_row_per_record(ran: Ran) -> None:
    frames = _tables(ran)
    assert list(frames) == list(export.TABLES)
    for name, frame in frames.items():
        assert list(frame.columns) == list(export.COLUMNS[name]), name
    with ran.platform.sessions() as s:
        count = {m: s.scalar(select(func.count()).select_from(m)) for m in (Trial, Step, Prediction, Answer)}
    assert len(frames["participants"]) == 3
    assert (len(frames["trials"]), len(frames["steps"])) == (count[Trial], count[Step])
    assert (len(frames["predictions"]), len(frames["answers"])) == (count[Prediction], count[Answer])
    assert frames["trials"]["n_steps"].sum() == count[Step]
    people = frames["participants"].set_index("participant_id")
    assert list(people["status"]) == ["completed", "completed", "active"]
    assert list(people["progress"]) == [1.0, 1.0, 0.0] and list(people["cell"]) == [0, 1, 2]
    assert people.loc[ran.participants[0], "condition_order"] == "naive,ioda,always-project"


def test_step_vectors_are_expanded_per_component(ran: Ran) -> None:
    steps = _tables(ran)["steps"]
    with ran.platform.sessions() as s:
        rows = {(r.trial_id, r.t): r for r in s.scalars(select(Step))}
    imagined_seen = False
    for record in steps.sample(200, random_state=0).itertuples(index=False):
        row = rows[(record.trial_id, record.t)]
        assert [record.x, record.y, record.goal_x, record.goal_y] == pytest.approx(row.state)
        assert [record.executed_action_x, record.executed_action_y] == pytest.approx(row.executed_action)
        assert [record.user_action_x, record.user_action_y] == pytest.approx(row.user_action)
        assert [record.policy_action_x, record.policy_action_y] == pytest.approx(row.policy_action)
        assert [record.next_x, record.next_y, record.next_goal_x, record.next_goal_y] == pytest.approx(row.next_state)
        assert bool(record.ood) == row.ood and record.ood_score == pytest.approx(row.ood_score)
        imagined = [record.imagined_x, record.imagined_y, record.imagined_goal_x, record.imagined_goal_y]
        if row.imagined_state is None:
            assert np.isnan(imagined).all()  # "empty when none"
        else:
            imagined_seen = True
            assert imagined == pytest.approx(row.imagined_state)
    assert steps["ood"].dtype == "boolean" and steps["at"].dt.tz is not None
    assert imagined_seen or steps["imagined_x"].isna().all()


def test_steps_and_predictions_are_placed_in_the_participants_plan(ran: Ran) -> None:
    frames = _tables(ran)
    orders = frames["participants"].set_index("participant_id")["condition_order"].str.split(",")
    teleop = frames["steps"][frames["steps"]["trial_kind"] == "teleop"]
    blocks = teleop.apply(lambda r: orders[r["participant_id"]].index(r["condition"]), axis=1)
    assert (teleop["block"] == blocks).all()  # block = the condition's position in the participant's order
    assert set(teleop["layout_index"]) == {0, 1, 2}
    assert (teleop["trial_number"] == teleop["block"] * 3 + teleop["layout_index"]).all()
    familiar = frames["steps"][frames["steps"]["trial_kind"] == "familiarisation"]
    rollouts = load_study(DEMO_STUDY).familiarisation.rollouts
    assert familiar["condition"].isna().all() and set(familiar["trial_number"]) == set(range(rollouts))

    predictions = frames["predictions"]
    assert len(predictions) == 2 * 6 * 3  # six declared trials, each once per condition
    assert set(predictions["layout_index"]) == set(range(6))
    first = predictions[predictions["layout_index"] == 0].iloc[0]
    assert [first.shown_x, first.shown_y, first.shown_goal_x, first.shown_goal_y] == [0.0, -0.6, 0.0, 0.7]
    error = (predictions["clicked_x"] - predictions["true_x"]).abs() + (
        predictions["clicked_y"] - predictions["true_y"]
    ).abs()
    assert np.allclose(error, predictions["error"])  # the stored error is the L1 distance of the click

    answers = frames["answers"]
    assert set(answers["questionnaire"]) == {"after_block", "final"}
    assert set(answers.loc[answers["questionnaire"] == "after_block", "block"]) == {0, 1, 2}
    assert answers.loc[answers["item_id"] == "differences", "value_text"].notna().all()


@pytest.mark.parametrize("chunk_size", [500, 20_000])
def test_the_zip_holds_the_same_tables_as_csv_and_parquet(ran: Ran, chunk_size: int) -> None:
    frames = _tables(ran)
    archive = _zip(ran, chunk_size)
    manifest = json.loads(archive.read("manifest.json"))
    assert manifest["row_counts"] == {name: len(frame) for name, frame in frames.items()}
    assert manifest["columns"] == {name: list(cols) for name, cols in export.COLUMNS.items()}
    assert manifest["study"]["slug"] == SLUG and manifest["database"] in ("sqlite", "postgresql")
    assert {"python", "ioda-study", "pandas", "pyarrow", "sqlalchemy"} <= set(manifest["software"])
    for name, frame in frames.items():
        parquet = pd.read_parquet(io.BytesIO(archive.read(f"{name}.parquet")))
        pd.testing.assert_frame_equal(parquet, frame, check_dtype=False)
        csv = pd.read_csv(archive.open(f"{name}.csv"))
        assert list(csv.columns) == list(frame.columns) and len(csv) == len(frame)
    row_groups = pq.ParquetFile(io.BytesIO(archive.read("steps.parquet"))).num_row_groups
    assert row_groups == -(-len(frames["steps"]) // chunk_size)  # streamed in chunks of chunk_size
    steps_csv = pd.read_csv(archive.open("steps.csv"))
    assert np.allclose(steps_csv["x"], frames["steps"]["x"]) and steps_csv["at"].str.endswith("Z").all()


def test_an_empty_study_exports_headers_only(platform: Platform) -> None:
    study = platform.install_study(DEMO_STUDY.read_text())
    buffer = io.BytesIO()
    with platform.sessions() as s:
        counts = export.export_study(s, study.id, buffer)
    assert counts == dict.fromkeys(export.TABLES, 0)
    archive = zipfile.ZipFile(buffer)
    for name in export.TABLES:
        assert archive.read(f"{name}.csv").decode().strip() == ",".join(export.COLUMNS[name])
        assert list(pd.read_parquet(io.BytesIO(archive.read(f"{name}.parquet"))).columns) == list(export.COLUMNS[name])
    with platform.sessions() as s, pytest.raises(LookupError):
        export.tables(s, study.id + 1)


def test_events_are_the_studys_own(platform: Platform) -> None:
    ran = Ran(platform, platform.install_study(DEMO_STUDY.read_text()).id, [platform.join(SLUG).id])
    store = platform.store
    store.record_event("connect", ran.participants[0], client_id="abc", ua="test")
    store.record_event("shutdown")  # a server event: no participant, no study
    store.record_event("withdraw", study_id=ran.study_id + 1)  # another study's withdrawal
    store.record_event("withdraw", study_id=ran.study_id)
    events = _tables(ran)["events"]
    assert list(events["kind"]) == ["connect", "withdraw"]
    assert events["participant_id"].iloc[0] == ran.participants[0] and pd.isna(events["participant_id"].iloc[1])
    assert json.loads(events["detail"].iloc[0]) == {"ua": "test"} and events["client_id"].iloc[0] == "abc"


def test_write_zip_takes_chunks_and_extra_files() -> None:
    chunks = (pd.DataFrame({"a": [i, i + 1], "b": ["x", None]}) for i in range(0, 6, 2))
    buffer = io.BytesIO()
    counts = export.write_zip({"things": chunks}, buffer, {"notes.txt": "hello"}, manifest={"k": 1})
    archive = zipfile.ZipFile(buffer)
    assert counts == {"things": 6} and archive.read("notes.txt") == b"hello"
    assert pd.read_csv(archive.open("things.csv"))["a"].tolist() == list(range(6))
    assert pd.read_parquet(io.BytesIO(archive.read("things.parquet")))["a"].tolist() == list(range(6))
    assert json.loads(archive.read("manifest.json"))["row_counts"] == {"things": 6}
