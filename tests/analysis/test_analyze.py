"""``ioda analyze`` on a simulated study, typed as a user types it, on SQLite and on PostgreSQL."""

from __future__ import annotations

import contextlib
import io
import json
import re
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pytest
from PIL import Image
from sqlalchemy import text

from analysis.database import open_database
from analysis.tables import COLUMNS, TABLES
from policies.artefacts import Manifest
from server.cli import main
from tests.analysis.conftest import PARTICIPANTS, SLUG, Simulated
from tests.cli import ioda

FIGURES = ("trajectories", "conditions", "alignment", "order_effects")


@dataclass(frozen=True)
class Analysed:
    simulated: Simulated
    out: Path
    proc: subprocess.CompletedProcess[str]

    def json(self, name: str) -> dict:
        return json.loads((self.out / name).read_text())

    @property
    def measures(self) -> pd.DataFrame:
        return pd.read_csv(self.out / "measures.csv")


@pytest.fixture(scope="module")
def analysed(simulated: Simulated, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Analysed]:
    """The command as a user types it on SQLite; on PostgreSQL the same entry point in this process
    (the analysis is the same code, and a second interpreter's start-up buys nothing there)."""
    out = tmp_path_factory.mktemp("analysis") / "out"
    args = ("analyze", "--db", simulated.url, "--study", SLUG, "--out", str(out))
    if simulated.backend == "sqlite":
        yield Analysed(simulated, out, ioda(*args))
        return
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(list(args))
    yield Analysed(simulated, out, subprocess.CompletedProcess(args, code, stdout.getvalue(), stderr.getvalue()))


def test_it_writes_tables_measures_stats_figures_and_the_report(analysed: Analysed) -> None:
    assert analysed.proc.returncode == 0, analysed.proc.stderr
    assert f"report: {analysed.out / 'report.html'}" in analysed.proc.stdout
    for name in TABLES:
        for ext in ("csv", "parquet"):
            assert (analysed.out / "tables" / f"{name}.{ext}").stat().st_size > 0, (name, ext)
    written = ("measures.csv", "measures.json", "trial_measures.csv", "prediction_measures.csv", "codebook.csv")
    for name in (*written, "stats.json", "study.yaml", "report.html", ".ioda-analysis"):
        assert (analysed.out / name).exists(), name
    for name in FIGURES:
        with Image.open(analysed.out / "figures" / f"{name}.png") as png:
            assert png.format == "PNG" and png.width >= 900 and png.height >= 400, name


def test_the_tables_hold_every_row_of_the_database(analysed: Analysed) -> None:
    engine = open_database(analysed.simulated.url)
    with engine.connect() as conn:
        count = {t: conn.execute(text(f"SELECT count(*) FROM {t}")).scalar() for t in ("trial", "step", "prediction")}
        answers = conn.execute(text("SELECT count(*) FROM answer")).scalar()
    engine.dispose()
    frames = {name: pd.read_parquet(analysed.out / "tables" / f"{name}.parquet") for name in TABLES}
    for name, frame in frames.items():
        assert list(frame.columns) == list(COLUMNS[name])
        assert list(pd.read_csv(analysed.out / "tables" / f"{name}.csv").columns) == list(COLUMNS[name])
    assert len(frames["participants"]) == PARTICIPANTS
    assert (len(frames["trials"]), len(frames["steps"]), len(frames["predictions"])) == tuple(count.values())
    assert len(frames["answers"]) == answers
    teleop = frames["steps"][frames["steps"]["trial_kind"] == "teleop"]
    assert teleop[["participant_id", "trial_id", "condition", "block", "layout_index"]].notna().all().all()


def test_measures_have_one_row_per_participant_and_condition(analysed: Analysed) -> None:
    analysis, m = analysed, analysed.measures
    assert len(m) == PARTICIPANTS * 3 and not m.duplicated(["participant_id", "condition"]).any()
    assert (m["n_trials"] == 2).all() and (m["n_predictions"] == 2).all()
    assert sorted(m.groupby("participant_id")["position"].apply(sorted).map(tuple).unique()) == [(1, 2, 3)]
    summary = analysed.json("measures.json")
    assert summary["n_participants"] == PARTICIPANTS and summary["prediction_error_metric"] == "l1"
    for cond, block in summary["per_condition"].items():
        mine = m[m["condition"] == cond]
        assert block["measures"]["prediction_error"]["mean"] == pytest.approx(mine["prediction_error"].mean())
        assert block["measures"]["success_rate"]["n"] == PARTICIPANTS
        assert block["success_pooled"]["successes"] == mine["n_success"].sum()
    assert {"likert_predictable", "tlx_raw", "tlx_mental", "scale_clarity", "final_natural"} <= set(m.columns)
    # the composite: the mean of its items, the reverse-coded one scored 8 − answer
    assert m["scale_clarity"].tolist() == pytest.approx(
        ((m["likert_predictable"] + 8 - m["likert_confusing"]) / 2).tolist()
    )
    assert (m.groupby("participant_id")["final_natural"].nunique() == 1).all()  # one answer per participant
    book = pd.read_csv(analysis.out / "codebook.csv").set_index("column")
    assert list(book.index) == list(m.columns)  # every column of measures.csv, in its order
    assert (
        book.loc["likert_confusing", "reverse_coded"] == "yes"
        and "confused me" in book.loc["likert_confusing", "prompt"]
    )
    assert book.loc["prediction_error", "unit"] == "m" and book.loc["prediction_error", "better"] == "lower"
    assert book.loc["scale_clarity", "items"] == "predictable, confusing"


def test_predictions_and_trials_agree_on_the_block(analysed: Analysed) -> None:
    tables = {n: pd.read_parquet(analysed.out / "tables" / f"{n}.parquet") for n in ("predictions", "trials")}
    joined = tables["predictions"].merge(tables["trials"], on="trial_id", suffixes=("", "_trial"))
    assert len(joined) == len(tables["predictions"])
    assert joined["block"].isna().all() and joined["block_trial"].isna().all()  # predictions come before any block


def test_the_effects_found_have_the_simulated_directions(analysed: Analysed) -> None:
    by = analysed.measures.groupby("condition").mean(numeric_only=True)
    # the controllers': naive cannot reach the subgoal outside the workspace, IODA can
    assert by.loc["naive", "success_rate"] < by.loc["ioda", "success_rate"]
    assert by.loc["naive", "prediction_error"] > by.loc["ioda", "prediction_error"]
    # the scripted participants': worse under always-project than under IODA, on every measure
    assert by.loc["always-project", "success_rate"] < by.loc["ioda", "success_rate"]
    assert by.loc["always-project", "prediction_error"] > by.loc["ioda", "prediction_error"]
    assert by.loc["always-project", "path_length"] > by.loc["ioda", "path_length"]
    succeeded = by.loc["always-project", "n_success"] > 0  # the planted lag may leave it no success at all
    assert not succeeded or by.loc["always-project", "completion_time_s"] > by.loc["ioda", "completion_time_s"]

    results = analysed.json("stats.json")
    pairs = {(p["a"], p["b"]): p for p in results["within_subjects"]["prediction_error"]["pairwise"]}
    assert pairs[("ioda", "always-project")]["rank_biserial"] == -1.0  # lower under IODA for every participant
    assert pairs[("naive", "ioda")]["rank_biserial"] == 1.0
    friedman = results["within_subjects"]["prediction_error"]["friedman"]
    assert friedman["n"] == PARTICIPANTS and friedman["p"] < 0.05 and friedman["small_sample"]
    logistic = {f["term"]: f for f in results["mixed_models"]["success_logistic"]["fixed_effects"]}
    assert logistic["naive vs ioda"]["ci95"][1] < 0 and logistic["always-project vs ioda"]["log_odds"] < 0
    timed = results["mixed_models"]["completion_time"]
    assert "no completion_time_s under naive: left out of the model" in timed["notes"]
    if succeeded:
        time = {f["term"]: f for f in timed["fixed_effects"]}
        assert time["always-project vs ioda"]["estimate"] > 0
    pooled = results["alignment"]["prediction_error~success_rate"]["pooled"]
    assert pooled["n"] == PARTICIPANTS * 3 and pooled["rho"] < 0 and pooled["ci95"][1] < 0
    within = results["alignment"]["prediction_error~success_rate"]["repeated_measures"]
    assert within["n"] == PARTICIPANTS and within["df"] == PARTICIPANTS * 3 - PARTICIPANTS - 1 and within["r"] < 0

    planned = results["planned"]
    primary = {r["contrast"]: r for r in planned["primary"]}
    vs_naive = primary["prediction_error: ioda − naive"]
    assert vs_naive["rejected"] and vs_naive["paired_t"]["d_z_ci95"][1] < 0 and vs_naive["as_expected"]
    assert vs_naive["normality"]["test"] == "Shapiro-Wilk" and vs_naive["n"] == PARTICIPANTS
    assert all(r["p_holm"] >= r["p"] for r in planned["primary"])
    flow = {s["stage"]: s["n"] for s in results["participant_flow"]["stages"]}
    assert flow["decided at consent"] == flow["completed"] == flow["analysed"] == PARTICIPANTS
    assert flow["withdrawn"] == flow["declined consent"] == 0


def test_the_report_is_self_contained_with_provenance(analysed: Analysed) -> None:
    page = (analysed.out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(FIGURES)
    assert not re.search(r"""(src|href)=['"](https?:|//|[^#'"]+\.(png|css|js))""", page)  # nothing outside the page
    policy = Manifest().entry("return-first", "policy")["sha256"]
    history = Manifest().entry("return-first", "history")["sha256"]
    assert policy in page and history in page
    assert "slug: short-steering" in page and "Friedman" in page and "Spearman" in page
    for section in ("Participant flow", "Planned tests (confirmatory)", "(exploratory)", "Codebook", "Carry-over"):
        assert section in page, section
    assert "small sample: n = 6" in page and "statsmodels" in page
    for status in (r["status"] for r in analysed.json("stats.json")["mixed_models"].values()):
        assert f"<b class='{'ok' if status == 'ok' else 'bad'}'>{status}</b>" in page


# -- bad input -------------------------------------------------------------------------------------
def analyze_cli(capsys: pytest.CaptureFixture[str], *args: str) -> subprocess.CompletedProcess[str]:
    """``ioda analyze ARGS`` in this process (the same entry point, without a second interpreter's start-up)."""
    code = main(["analyze", *args])
    got = capsys.readouterr()
    return subprocess.CompletedProcess(["ioda", "analyze", *args], code, got.out, got.err)


def _one_line(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("ioda analyze: error: ")
    return lines[0]


def test_an_unknown_study_names_the_ones_there_are(
    analysed: Analysed, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = str(tmp_path / "o")
    line = _one_line(analyze_cli(capsys, "--db", analysed.simulated.url, "--study", "no-such", "--out", out))
    assert "no study 'no-such'" in line and SLUG in line
    assert not (tmp_path / "o").exists()


def test_a_condition_without_data_is_reported_and_the_rest_computed(
    analysed: Analysed, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if analysed.simulated.backend != "sqlite":
        pytest.skip("edits a copy of the SQLite file; the PostgreSQL run covers the reading, not this edit")
    copy = tmp_path / "copy.sqlite3"
    copy.write_bytes(Path(analysed.simulated.url.removeprefix("sqlite:///")).read_bytes())
    engine = open_database(f"sqlite:///{copy}")
    with engine.begin() as conn:  # everything the participants did under always-project
        conn.exec_driver_sql("PRAGMA foreign_keys=ON")
        for table in ("prediction", "answer"):
            conn.execute(text(f"DELETE FROM {table} WHERE condition = 'always-project'"))
        conn.execute(
            text("DELETE FROM step WHERE trial_id IN (SELECT id FROM trial WHERE condition = 'always-project')")
        )
        conn.execute(text("DELETE FROM trial WHERE condition = 'always-project'"))
    engine.dispose()
    out = tmp_path / "out"
    line = _one_line(analyze_cli(capsys, "--db", f"sqlite:///{copy}", "--study", SLUG, "--out", str(out)))
    assert "no completed teleop trial under always-project" in line and str(out) in line
    m = pd.read_csv(out / "measures.csv")
    assert set(m["condition"]) == {"naive", "ioda"} and len(m) == PARTICIPANTS * 2
    within = json.loads((out / "stats.json").read_text())["within_subjects"]["success_rate"]
    assert within["missing_conditions"] == ["always-project"] and "skipped" in within["friedman"]
    assert [(p["a"], p["b"]) for p in within["pairwise"]] == [("naive", "ioda")]
    assert "What could not be computed" in (out / "report.html").read_text()
    assert len(list((out / "figures").glob("*.png"))) == len(FIGURES)
