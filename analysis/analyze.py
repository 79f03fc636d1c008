"""``ioda analyze``: from a study database to tables, measures, statistics, figures and a report.

:func:`analyze` writes, into ``out``:

- ``tables/{participants,trials,steps,predictions,answers,events}.{csv,parquet}``: the tidy tables;
- ``trial_measures.csv``: one row per teleop trial (success recomputed, times, path length, OOD share);
- ``measures.csv`` and ``measures.json``: one row per participant × condition, and its summary;
- ``stats.json``: every test, model and correlation, each with n, assumptions, CIs and small-sample flags;
- ``figures/*.png``: trajectories, conditions, alignment, order effects;
- ``study.yaml`` and ``report.html`` (self-contained: the figures are embedded).

What cannot be computed (an empty study, a condition without data) is reported in
:attr:`Analysis.problems` and in the report, and everything else is still written. A database that
cannot be read, or a study that is not there, raises :class:`AnalysisError` before anything is written.

Example (a notebook):
    >>> from analysis.analyze import analyze
    >>> result = analyze("sqlite:///var/ioda.sqlite3", "steering-demo", Path("out/analysis"))
    >>> result.measures.groupby("condition")["success_rate"].mean()
"""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from sqlalchemy import URL, Engine
from sqlalchemy.exc import DBAPIError

from analysis import figures, stats
from analysis.database import DatabaseError, find_study, open_database, read_snapshot, redact
from analysis.files import versions, write_tables
from analysis.json_values import write_json
from analysis.measures import MEASURES, METRICS, measures, trial_measures
from analysis.mixed import logistic_mixed_model, mixed_model
from analysis.tables import tables
from analysis.within import within_subjects
from study.definition import StudyDefinition, StudyDefinitionError, load_study

__all__ = ["Analysis", "AnalysisError", "analyze", "provenance", "run_statistics", "summarise"]

TESTED = ("success_rate", "completion_time_s", "trial_time_s", "path_length", "ood_fraction", "prediction_error")
"""Measures that get the within-subjects tests, besides the questionnaires' Likert items and raw TLX."""
REFERENCE = "ioda"
"""The condition the mixed models compare the others with, when the study has it."""
SOFTWARE = ("ioda-study", "numpy", "pandas", "scipy", "statsmodels", "matplotlib", "sqlalchemy", "pyarrow")


class AnalysisError(Exception):
    """Nothing can be analysed: the database cannot be read, or the study is not in it. One line."""


@dataclass
class Analysis:
    """What :func:`analyze` computed and wrote."""

    out: Path
    study: dict[str, Any]
    definition: StudyDefinition | None
    conditions: list[str]
    tables: dict[str, pd.DataFrame]
    trials: pd.DataFrame
    measures: pd.DataFrame
    summary: dict[str, Any]
    stats: dict[str, Any]
    provenance: dict[str, Any]
    figures: dict[str, Path] = field(default_factory=dict)
    report: Path | None = None
    problems: list[str] = field(default_factory=list)
    seconds: float = 0.0


# -- summaries and statistics --------------------------------------------------------------------------
def tested_measures(measures: pd.DataFrame) -> list[str]:
    """The measures the within-subjects tests run on: the task and alignment measures, Likert items, raw TLX."""
    extra = [c for c in measures.columns if c.startswith("likert_") or c.endswith("_raw")]
    return [c for c in (*TESTED, *extra) if c in measures]


def summarise(measures: pd.DataFrame, trials: pd.DataFrame, conditions: Sequence[str], metric: str) -> dict[str, Any]:
    """``measures.json``: per condition and measure, the participants' n, mean, SD, median and t 95% CI;
    per condition, success pooled over trials with its Wilson 95% CI."""
    done = trials[trials["complete"]]
    per_condition: dict[str, Any] = {}
    for cond in conditions:
        mine = measures[measures["condition"] == cond]
        tried = done[done["condition"] == cond]
        wins = int(tried["success"].sum())
        per_condition[cond] = {
            "participants": int(mine["participant_id"].nunique()),
            "measures": {m: stats.describe(mine[m]) for m in tested_measures(measures)},
            "success_pooled": {
                "trials": len(tried),
                "successes": wins,
                "rate": wins / len(tried) if len(tried) else None,
                "wilson_ci95": list(stats.wilson(wins, len(tried))),
            },
        }
    return {
        "unit": "participant × condition; means over participants with t-based 95% CIs",
        "prediction_error_metric": metric,
        "n_participants": int(measures["participant_id"].nunique()) if len(measures) else 0,
        "conditions": list(conditions),
        "measures": {m: MEASURES[m].__dict__ if m in MEASURES else {"label": m} for m in tested_measures(measures)},
        "incomplete_trials": int((~trials["complete"]).sum()),
        "per_condition": per_condition,
    }


def run_statistics(measures: pd.DataFrame, trials: pd.DataFrame, conditions: Sequence[str]) -> dict[str, Any]:
    """Every test of the report: within-subjects tests per measure, the mixed models, the correlations,
    and the order effects (the same tests over positions instead of conditions)."""
    done = trials[trials["complete"]].assign(success=lambda t: t["success"].astype(float))
    reference = REFERENCE if REFERENCE in conditions else (conditions[0] if conditions else None)
    within = {m: within_subjects(measures, m, conditions) for m in tested_measures(measures)}
    models = {
        "success_logistic": logistic_mixed_model(done, "success", conditions, reference),
        "success_linear": mixed_model(done, "success", conditions, reference),
        "completion_time": mixed_model(done[done["success"] == 1], "completion_time_s", conditions, reference),
    }
    correlations = {}
    for performance in ("success_rate", "completion_time_s"):
        data = measures.dropna(subset=["prediction_error", performance]) if len(measures) else measures
        result = stats.spearman(data.get("prediction_error", []), data.get(performance, []))
        result["x"], result["y"] = "prediction_error", performance
        result["unit"] = "participant × condition (each participant contributes one point per condition)"
        result["assumptions"] = [
            "monotonic association; points are not independent (repeated per participant), so p is optimistic",
            "95% CI from Fisher's z with Bonett & Wright's standard error",
        ]
        correlations[f"prediction_error~{performance}"] = result
    positions = measures.dropna(subset=["position"]).assign(condition=lambda m: "block " + m["position"].astype(str))
    labels = [f"block {p}" for p in sorted(positions["position"].unique())] if len(positions) else []
    order = {m: within_subjects(positions, m, labels) for m in ("success_rate", "completion_time_s") if m in measures}
    return {
        "reference": reference,
        "within_subjects": within,
        "mixed_models": models,
        "correlations": correlations,
        "order_effects": order,
    }


# -- provenance ----------------------------------------------------------------------------------
def provenance(
    url: str | URL, study: Mapping[str, Any], definition: StudyDefinition | None, rows: Mapping[str, int]
) -> dict[str, Any]:
    """Where the numbers come from: database (password masked), time, software, study and artefact hashes."""
    from policies.artefacts import ARTEFACTS_DIR, MANIFEST_NAME, ArtefactError, Manifest

    artefacts: dict[str, Any] = {}
    if definition is not None:
        variant = definition.policy_variant
        try:
            manifest = Manifest()
            for kind in ("policy", "history", "detector"):
                entry = manifest.entry(variant, kind)
                artefacts[kind] = {"file": entry.get("file"), "sha256": entry.get("sha256")}
        except ArtefactError as exc:
            artefacts["error"] = str(exc)
        artefacts = {"variant": variant, "manifest": str(ARTEFACTS_DIR / MANIFEST_NAME), **artefacts}
        artefacts["note"] = (
            "hashes of this checkout's shipped artefacts; the database does not record which artefacts the server ran"
        )
    return {
        "database": redact(url),
        "exported_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "study": {k: study[k] for k in ("slug", "title", "definition_sha256", "created_at") if k in study},
        "software": versions(SOFTWARE),
        "artefacts": artefacts,
        "rows": dict(rows),
    }


# -- the whole analysis --------------------------------------------------------------------------------
def _conditions(definition: StudyDefinition | None, frames: Mapping[str, pd.DataFrame]) -> list[str]:
    if definition is not None:
        return list(definition.conditions)
    seen = pd.concat([frames["trials"]["condition"], frames["predictions"]["condition"]]).dropna()
    return list(dict.fromkeys(seen))


def _problems(
    frames: Mapping[str, pd.DataFrame], measures: pd.DataFrame, conditions: Sequence[str], slug: str
) -> list[str]:
    problems = []
    if frames["participants"].empty:
        return [f"study {slug!r} has no participants yet: wrote empty tables and a report without results"]
    if measures.empty or measures["n_trials"].sum() == 0:
        problems.append(f"study {slug!r} has no completed teleop trial yet: no task measures")
    else:
        have = set(measures.loc[measures["n_trials"] > 0, "condition"])
        missing = [c for c in conditions if c not in have]
        if missing:
            problems.append(f"no completed teleop trial under {', '.join(missing)}: those comparisons are left out")
    return problems


def analyze(db: str | Engine, slug: str, out: Path, *, metric: str = "l1") -> Analysis:
    """Analyse study ``slug`` of database ``db`` (a URL or an engine) into the folder ``out``.

    Args:
        db: a SQLAlchemy URL (SQLite or PostgreSQL) or an engine on the study database.
        slug: the study's slug.
        out: the output folder (created; files in it are overwritten).
        metric: the distance d of the prediction error: ``l1`` (default), ``l2`` or ``linf``.

    Raises:
        AnalysisError: the database cannot be read, the study is not in it, or ``metric`` is unknown.
    """
    started = time.perf_counter()
    if metric not in METRICS:
        raise AnalysisError(f"unknown distance {metric!r}; expected one of {', '.join(METRICS)}")
    try:
        engine = open_database(db) if isinstance(db, str) else db
    except DatabaseError as exc:
        raise AnalysisError(str(exc)) from None
    try:
        with read_snapshot(engine) as conn:
            row = find_study(conn, slug)
            frames = tables(conn, row.id)
    except (DatabaseError, LookupError) as exc:
        raise AnalysisError(str(exc)) from None
    except DBAPIError as exc:  # the database went away, or refused a read, half-way
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig is not None else type(exc).__name__
        raise AnalysisError(f"cannot read {redact(engine.url)}: {reason}") from None
    finally:
        if isinstance(db, str):
            engine.dispose()
    study = dict(row._mapping)
    problems: list[str] = []
    try:
        definition: StudyDefinition | None = load_study(study["definition_yaml"])
    except StudyDefinitionError as exc:
        definition = None
        problems.append(f"the stored study definition no longer validates ({exc}); conditions taken from the data")
    conditions = _conditions(definition, frames)

    out.mkdir(parents=True, exist_ok=True)
    counts = write_tables(frames, out / "tables")
    (out / "study.yaml").write_text(study["definition_yaml"])
    trials = trial_measures(frames)
    table = measures(frames, metric, trials=trials)
    problems += _problems(frames, table, conditions, slug)
    trials.to_csv(out / "trial_measures.csv", index=False)
    table.to_csv(out / "measures.csv", index=False)
    summary = summarise(table, trials, conditions, metric)
    write_json(out / "measures.json", summary)
    results = run_statistics(table, trials, conditions)
    write_json(out / "stats.json", results)

    drawn = {
        "trajectories": figures.trajectories(frames, trials, conditions),
        "conditions": figures.conditions(table, trials, conditions),
        "alignment": figures.alignment(table, conditions),
        "order_effects": figures.order_effects(table, conditions),
    }
    paths = {name: figures.save(fig, out / "figures" / f"{name}.png") for name, fig in drawn.items()}
    result = Analysis(
        out=out,
        study={k: v for k, v in study.items() if k != "definition_yaml"},
        definition=definition,
        conditions=conditions,
        tables=frames,
        trials=trials,
        measures=table,
        summary=summary,
        stats=results,
        provenance=provenance(engine.url, study, definition, counts),
        figures=paths,
        problems=problems,
    )
    from analysis.report import write_report

    result.report = write_report(result, study["definition_yaml"], out / "report.html")
    result.seconds = time.perf_counter() - started
    return result
