"""Bad input to ``ioda analyze``: one line naming the problem, exit code 2, and whatever can be computed is written."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from analysis.database import redact
from analysis.tables import COLUMNS, TABLES
from server.cli import main
from server.headless import simulate_study
from tests.analysis.conftest import SHORT_STUDY, SLUG

REPO = Path(__file__).resolve().parents[2]


def _analyze(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    """Run ``ioda analyze ARGS`` in this process; assert exit 2 and one line on stderr, and return it."""
    code = main(["analyze", *args])
    got = capsys.readouterr()
    lines = [line for line in got.err.splitlines() if line.strip()]
    assert code == 2, (code, got.out, got.err)
    assert len(lines) == 1 and "Traceback" not in got.err, got.err
    return lines[0]


def test_an_empty_study_writes_the_empty_tables_and_a_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url = f"sqlite:///{tmp_path}/empty.sqlite3"
    simulate_study(url, SHORT_STUDY.read_text(), 0)  # the study is installed, nobody has joined
    out = tmp_path / "out"
    line = _analyze(capsys, "--db", url, "--study", SLUG, "--out", str(out))
    assert line == (
        f"ioda analyze: error: study '{SLUG}' has no participants yet: "
        f"wrote empty tables and a report without results (the rest is in {out})"
    )
    for name in TABLES:
        assert (out / "tables" / f"{name}.csv").read_text().strip() == ",".join(COLUMNS[name])
        assert pd.read_parquet(out / "tables" / f"{name}.parquet").empty
    assert pd.read_csv(out / "measures.csv").empty
    page = (out / "report.html").read_text()
    assert "has no participants yet" in page and "slug: short-steering" in page
    assert len(list((out / "figures").glob("*.png"))) == 4  # each saying it has no data


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("not a url", "not a database URL"),
        ("mysql://someone:s3cret@127.0.0.1/db", "cannot use the database URL mysql://someone:***@127.0.0.1/db"),
        ("postgresql://someone:s3cret@127.0.0.1:9/db", "cannot connect to the database at postgresql+psycopg://"),
        ("sqlite:////no/such/folder/ioda.sqlite3", "no SQLite database at /no/such/folder/ioda.sqlite3"),
    ],
)
def test_a_bad_database_url(url: str, expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    line = _analyze(capsys, "--db", url, "--study", SLUG, "--out", str(tmp_path / "out"))
    assert expected in line and "s3cret" not in line
    assert not (tmp_path / "out").exists()


def test_a_database_that_is_not_a_study_database(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sqlite3.connect(tmp_path / "other.sqlite3").execute("CREATE TABLE something (x INTEGER)").connection.close()
    line = _analyze(capsys, "--db", f"sqlite:///{tmp_path}/other.sqlite3", "--study", SLUG, "--out", str(tmp_path))
    assert "is not a study database" in line


def test_an_unknown_metric_is_refused_by_the_parser(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stopped:
        main(["analyze", "--db", "sqlite://", "--study", SLUG, "--out", "x", "--metric", "cosine"])
    assert stopped.value.code == 2 and "invalid choice: 'cosine'" in capsys.readouterr().err


def test_urls_in_messages_and_reports_hide_the_password() -> None:
    assert redact("postgresql+psycopg://u:s3cret@db.example/ioda") == "postgresql+psycopg://u:***@db.example/ioda"
    assert "s3cret" not in redact("::u:s3cret@")


def test_the_analysis_never_imports_the_server() -> None:
    code = (
        "import sys, analysis.analyze, analysis.database, analysis.tables, analysis.files, analysis.measures,"
        " analysis.stats, analysis.within, analysis.mixed, analysis.figures, analysis.report, analysis.planned,"
        " analysis.alignment, analysis.power, analysis.montecarlo, analysis.exported, analysis.flow\n"
        "served = sorted(m for m in sys.modules if m == 'server' or m.startswith('server.'))\n"
        "assert not served, served\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
