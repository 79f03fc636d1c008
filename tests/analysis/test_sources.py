"""Where ``ioda analyze`` reads from and writes to: the export (zip or folder) gives the database's numbers;
study names as every command takes them; the output folder is replaced whole or not at all; the all-success
pilot gets a full report."""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest

from analysis.analyze import analyze
from analysis.database import find_study, open_database, read_snapshot
from analysis.measures import trial_measures
from analysis.tables import tables
from server.cli import main
from server.export import write_zip
from server.headless import simulate_study, study_slug
from tests.analysis.conftest import SHORT_STUDY, SLUG, Simulated

ALL_SUCCESS = Path(__file__).with_name("all_success.yaml")


def _cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    got = capsys.readouterr()
    return code, got.out, got.err


@pytest.fixture(scope="module")
def sqlite(simulated: Simulated) -> Simulated:
    if simulated.backend != "sqlite":
        pytest.skip("the export and the output folder do not depend on the backend; the SQLite run covers them")
    return simulated


@pytest.fixture(scope="module")
def exported(sqlite: Simulated, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The study's export zip, written by the server's export code from the same tables."""
    engine = open_database(sqlite.url)
    with read_snapshot(engine) as conn:
        row = find_study(conn, SLUG)
        frames = tables(conn, row.id)
    engine.dispose()
    path = tmp_path_factory.mktemp("export") / f"{SLUG}.zip"
    manifest = {"study": {"slug": row.slug, "title": row.title, "sha256": row.definition_sha256}}
    with path.open("wb") as f:
        write_zip(frames, f, {"study.yaml": row.definition_yaml}, manifest=manifest)
    yield path


def _numbers(out: Path) -> tuple[pd.DataFrame, dict]:
    stats = json.loads((out / "stats.json").read_text())
    return pd.read_csv(out / "measures.csv"), stats


def test_the_export_gives_the_databases_measures_and_statistics(
    sqlite: Simulated, exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from_db, from_zip, from_folder = tmp_path / "db", tmp_path / "zip", tmp_path / "folder"
    assert _cli(capsys, "analyze", "--db", sqlite.url, "--study", SLUG, "--out", str(from_db))[0] == 0
    assert _cli(capsys, "analyze", "--export", str(exported), "--out", str(from_zip))[0] == 0
    with zipfile.ZipFile(exported) as zf:
        zf.extractall(tmp_path / "unzipped" / "inner")
    code, _, err = _cli(
        capsys, "analyze", "--export", str(tmp_path / "unzipped"), "--study", SLUG, "--out", str(from_folder)
    )
    assert code == 0, err
    measures, stats = _numbers(from_db)
    for other in (from_zip, from_folder):
        their_measures, their_stats = _numbers(other)
        pd.testing.assert_frame_equal(measures, their_measures)
        assert their_stats == stats
    assert f"export {exported}" in (from_zip / "report.html").read_text()


def test_a_bad_export_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], exported: Path) -> None:
    (tmp_path / "x.zip").write_text("not a zip")
    for path, expected in ((tmp_path / "x.zip", "cannot read the export"), (tmp_path, "is not a study export")):
        code, _, err = _cli(capsys, "analyze", "--export", str(path), "--out", str(tmp_path / "o"))
        assert code == 2 and len(err.strip().splitlines()) == 1 and expected in err and "Traceback" not in err
    code, _, err = _cli(capsys, "analyze", "--export", str(exported), "--study", "other", "--out", str(tmp_path / "o"))
    assert code == 2 and f"holds study '{SLUG}', not 'other'" in err
    assert not (tmp_path / "o").exists()


def test_every_command_takes_a_study_file_or_shipped_name(
    sqlite: Simulated, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert study_slug("demo") == "steering-demo" and study_slug(str(SHORT_STUDY)) == SLUG
    assert study_slug("no-such-study") is None
    code, out, err = _cli(
        capsys, "analyze", "--db", sqlite.url, "--study", str(SHORT_STUDY), "--out", str(tmp_path / "o")
    )
    assert code == 0 and f"study: {SLUG}" in out, err
    code, _, err = _cli(capsys, "analyze", "--db", sqlite.url, "--study", "demo", "--out", str(tmp_path / "p"))
    assert code == 2 and "no study 'demo' or 'steering-demo'" in err and SLUG in err  # says what there is


def test_a_rerun_replaces_the_output_whole_and_a_failed_one_leaves_it(
    sqlite: Simulated, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    analyze(sqlite.url, SLUG, out)
    (out / "left-over.txt").write_text("from an earlier run")
    before = (out / "stats.json").read_text()
    code, _, err = _cli(capsys, "analyze", "--db", sqlite.url, "--study", "no-such", "--out", str(out))
    assert code == 2 and (out / "left-over.txt").exists() and (out / "stats.json").read_text() == before
    empty = f"sqlite:///{tmp_path}/empty.sqlite3"
    simulate_study(empty, SHORT_STUDY.read_text(), 0)
    code, _, err = _cli(capsys, "analyze", "--db", empty, "--study", SLUG, "--out", str(out))
    assert code == 2 and "no participants yet" in err  # written, as a whole: nothing of the earlier run is left
    assert not (out / "left-over.txt").exists() and pd.read_csv(out / "measures.csv").empty
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]  # no temporary folder left behind
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("")
    code, _, err = _cli(capsys, "analyze", "--db", sqlite.url, "--study", SLUG, "--out", str(tmp_path / "mine"))
    assert code == 2 and "holds files of something else" in err and (tmp_path / "mine" / "thesis.tex").exists()


def _only_successes(frames: dict[str, pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """The successful IODA trials, and a copy of each as an always-project trial in that condition's block (how
    often the scripted participants succeed under always-project changes with the policies; this does not)."""
    trials, steps = frames["trials"], frames["steps"]
    won = trials[trials["trial_id"].isin(trial_measures(frames).query("success & condition == 'ioda'")["trial_id"])]
    assert len(won), "the scripted participants never succeeded under IODA"
    order = frames["participants"].set_index("participant_id")["condition_order"].str.split(",")
    copy = won.assign(trial_id=won["trial_id"] + 100_000, condition="always-project")
    copy["block"] = [order[p].index("always-project") for p in copy["participant_id"]]
    moved = steps[steps["trial_id"].isin(won["trial_id"])]
    moved = moved.assign(trial_id=moved["trial_id"] + 100_000, condition="always-project")
    moved["block"] = copy.set_index(copy["trial_id"])["block"].reindex(moved["trial_id"]).to_numpy()
    others = trials[trials["kind"] != "teleop"]
    trials = pd.concat([others, won, copy], ignore_index=True).astype(trials.dtypes.to_dict())
    kept = steps[steps["trial_id"].isin(trials["trial_id"])]
    return frames | {
        "trials": trials,
        "steps": pd.concat([kept, moved], ignore_index=True).astype(steps.dtypes.to_dict()),
    }


def test_the_all_success_pilot_gets_a_full_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # a two-condition study's export with only its successful teleop trials: every trial succeeded
    url = f"sqlite:///{tmp_path}/pilot.sqlite3"
    simulate_study(url, ALL_SUCCESS.read_text(), 4)
    engine = open_database(url)
    with read_snapshot(engine) as conn:
        row = find_study(conn, "all-success")
        frames = tables(conn, row.id)
    engine.dispose()
    frames = _only_successes(frames)
    pilot = tmp_path / "pilot.zip"
    with pilot.open("wb") as f:
        write_zip(frames, f, {"study.yaml": row.definition_yaml}, manifest={"study": {"slug": row.slug}})
    code, _, err = _cli(capsys, "analyze", "--export", str(pilot), "--out", str(tmp_path / "o"))
    assert code == 0 and err == "", err  # no problem, and no warning on stderr
    stats = json.loads((tmp_path / "o" / "stats.json").read_text())
    trials = pd.read_csv(tmp_path / "o" / "trial_measures.csv")
    assert trials["success"].all() and set(trials["condition"]) == {"ioda", "always-project"}
    for name in ("success_logistic", "success_linear"):
        model = stats["mixed_models"][name]
        assert model["status"] == "skipped" and "1 in every row" in model["reason"]
    assert all(m["status"] != "failed" for m in stats["mixed_models"].values())
    (contrast,) = stats["planned"]["primary"]
    assert contrast["p"] == 1.0 and not contrast["rejected"]  # every difference is zero
    page = (tmp_path / "o" / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 4 and "Planned tests" in page and "Codebook" in page
