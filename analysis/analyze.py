"""``ioda analyze``: from a study database (or its export) to tables, measures, statistics, figures and a report.

:func:`analyze` writes, into ``out`` (as a whole, or not at all: see :mod:`analysis.output`):

- ``tables/{participants,trials,steps,predictions,answers,events}.{csv,parquet}``: the tidy tables;
- ``trial_measures.csv`` (one row per teleop trial) and ``prediction_measures.csv`` (one per prediction);
- ``measures.csv`` and ``measures.json``: one row per participant × condition, and its summary;
- ``codebook.csv``: every column of ``measures.csv``, its unit, direction and definition;
- ``stats.json``: the participant flow, the planned tests, then every exploratory test, model and correlation;
- ``figures/*.png``: trajectories, conditions, alignment, order effects;
- ``study.yaml`` and ``report.html`` (self-contained: the figures are embedded).

What cannot be computed (an empty study, a condition without data) is reported in
:attr:`Analysis.problems` and in the report, and everything else is still written. A database or
export that cannot be read, or a study that is not there, raises :class:`AnalysisError` before
anything is written.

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
from analysis.alignment import alignment_correlations
from analysis.carryover import carry_over, learning
from analysis.codebook import codebook
from analysis.database import DatabaseError, find_study, open_database, read_snapshot, redact
from analysis.exported import ExportError, read_export
from analysis.files import versions, write_tables
from analysis.flow import participant_flow
from analysis.json_values import write_json
from analysis.measures import ALL_MEASURES, METRICS, TASK_MEASURES, measures, prediction_measures, trial_measures
from analysis.mixed import logistic_mixed_model, mixed_model
from analysis.output import OutputError, staged
from analysis.planned import EXPLORATORY_NOTE, planned_tests
from analysis.tables import tables
from analysis.within import within_subjects
from policies.tasks import Task, default_task, task_named
from study.analysis_plan import AnalysisPlan
from study.definition import StudyDefinition, StudyDefinitionError, load_study

__all__ = [
    "Analysis",
    "AnalysisError",
    "Source",
    "analyze",
    "load_source",
    "provenance",
    "run_pilot",
    "run_statistics",
    "summarise",
]

TESTED = ("success_rate", "completion_time_s", "trial_time_s", "path_length", "ood_fraction", "prediction_error")
"""Measures that get the within-subjects tests, besides the questionnaires' Likert items, scales and raw TLX."""
REFERENCE = "ioda"
"""The condition the mixed models compare the others with, when the study has it."""
SOFTWARE = ("ioda-study", "numpy", "pandas", "scipy", "statsmodels", "pingouin", "matplotlib", "sqlalchemy", "pyarrow")
PERFORMANCE = ("success_rate", "completion_time_s")
"""The performance measures the alignment correlations use."""


class AnalysisError(Exception):
    """Nothing can be analysed: the database or export cannot be read, or the study is not in it. One line."""


@dataclass
class Source:
    """The study and its tidy tables, from a database or an export."""

    study: dict[str, Any]
    frames: dict[str, pd.DataFrame]
    where: str
    """The database URL (password masked) or the export's path."""
    url: str | URL | None = None


@dataclass
class Analysis:
    """What :func:`analyze` computed and wrote."""

    out: Path
    study: dict[str, Any]
    definition: StudyDefinition | None
    conditions: list[str]
    tables: dict[str, pd.DataFrame]
    trials: pd.DataFrame
    predictions: pd.DataFrame
    measures: pd.DataFrame
    summary: dict[str, Any]
    stats: dict[str, Any]
    codebook: list[dict[str, Any]]
    provenance: dict[str, Any]
    figures: dict[str, Path] = field(default_factory=dict)
    report: Path | None = None
    problems: list[str] = field(default_factory=list)
    seconds: float = 0.0


# -- summaries and statistics --------------------------------------------------------------------------
def tested_measures(measures: pd.DataFrame) -> list[str]:
    """The measures the within-subjects tests run on: task and alignment measures, Likert items, scales, raw TLX."""
    extra = [c for c in measures.columns if c in TASK_MEASURES]  # the study's task's own (water per pot, …)
    extra += [c for c in measures.columns if c.startswith(("likert_", "scale_")) or c.endswith("_raw")]
    extra = [c for c in extra if not c.startswith("final_")]
    return [c for c in (*TESTED, *extra) if c in measures]


def _describe(measure: str, values: pd.Series, tried: pd.DataFrame) -> dict[str, Any]:
    out = stats.describe(values)
    if measure == "success_rate":  # a rate: the Wilson interval of the pooled trials, never a t-interval
        pooled = stats.success_rate(tried["success"])
        out |= {"ci95": pooled["wilson_ci95"], "ci_method": "Wilson, trials pooled"}
    elif measure == "ood_fraction":
        out["ci95"] = [None if v is None else min(max(v, 0.0), 1.0) for v in out["ci95"]]
        out["ci_method"] = "t, clipped to [0, 1]"
    return out


def summarise(measures: pd.DataFrame, trials: pd.DataFrame, conditions: Sequence[str], metric: str) -> dict[str, Any]:
    """``measures.json``: per condition and measure, the participants' n, mean, SD, median and 95% CI (Wilson
    for the success rate, t otherwise); per condition, success pooled over trials with its Wilson 95% CI."""
    done = trials[trials["complete"]]
    per_condition: dict[str, Any] = {}
    for cond in conditions:
        mine = measures[measures["condition"] == cond]
        tried = done[done["condition"] == cond]
        per_condition[cond] = {
            "participants": int(mine["participant_id"].nunique()),
            "measures": {m: _describe(m, mine[m], tried) for m in tested_measures(measures)},
            "success_pooled": stats.success_rate(tried["success"]),
        }
    final = [c for c in measures.columns if c.startswith("final_")]
    people = measures.drop_duplicates("participant_id") if len(measures) else measures
    return {
        "unit": "participant × condition; means over participants with 95% CIs (Wilson for success, t otherwise)",
        "prediction_error_metric": metric,
        "n_participants": int(measures["participant_id"].nunique()) if len(measures) else 0,
        "conditions": list(conditions),
        "measures": {
            m: ALL_MEASURES[m].__dict__ if m in ALL_MEASURES else {"label": m} for m in tested_measures(measures)
        },
        "incomplete_trials": int((~trials["complete"]).sum()),
        "per_condition": per_condition,
        "per_participant": {c: stats.describe(people[c]) for c in final},
    }


def _models(trials: pd.DataFrame, predictions: pd.DataFrame, conditions: Sequence[str]) -> dict[str, Any]:
    done = trials[trials["complete"]].assign(success=lambda t: t["success"].astype(float))
    reference = REFERENCE if REFERENCE in conditions else (conditions[0] if conditions else None)
    return {
        "success_logistic": logistic_mixed_model(done, "success", conditions, reference),
        "success_linear": mixed_model(done, "success", conditions, reference),
        "completion_time": mixed_model(done[done["success"] == 1], "completion_time_s", conditions, reference),
        "prediction_error": mixed_model(predictions, "prediction_error", conditions, reference, order="trial_number"),
    }


def run_statistics(
    measures: pd.DataFrame,
    trials: pd.DataFrame,
    conditions: Sequence[str],
    predictions: pd.DataFrame | None = None,
    definition: StudyDefinition | None = None,
) -> dict[str, Any]:
    """Every test of the report: the planned tests first, then (exploratory) the within-subjects tests per
    measure, the mixed models, the alignment correlations, carry-over, learning and the order effects."""
    if predictions is None:
        predictions = pd.DataFrame(columns=["participant_id", "condition", "trial_number", "prediction_error"])
    plan = definition.analysis if definition is not None else None
    models = _models(trials, predictions, conditions)
    positions = measures.dropna(subset=["position"]).assign(condition=lambda m: "block " + m["position"].astype(str))
    labels = [f"block {p}" for p in sorted(positions["position"].unique())] if len(positions) else []
    order = {m: within_subjects(positions, m, labels) for m in ("success_rate", "completion_time_s") if m in measures}
    carried = [plan.primary] if plan is not None else []
    carried += [m for m in ("prediction_error", *PERFORMANCE) if m not in carried]
    return {
        "reference": models["success_linear"].get("reference"),
        "planned": planned_tests(measures, plan, conditions),
        "exploratory_note": EXPLORATORY_NOTE,
        "within_subjects": {m: within_subjects(measures, m, conditions) for m in tested_measures(measures)},
        "mixed_models": models,
        "alignment": alignment_correlations(measures, conditions, performance=PERFORMANCE),
        "carry_over": {m: carry_over(measures, m, conditions) for m in carried},
        "learning": learning(trials, models),
        "order_effects": order,
    }


# -- provenance ----------------------------------------------------------------------------------
def provenance(
    where: str, study: Mapping[str, Any], definition: StudyDefinition | None, rows: Mapping[str, int]
) -> dict[str, Any]:
    """Where the numbers come from: database (password masked) or export, time, software, study and artefacts."""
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
    keys = ("slug", "title", "definition_sha256", "created_at", "exported_at", "export_sha256")
    return {
        "database": where,
        "exported_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "study": {k: study[k] for k in keys if study.get(k) is not None},
        "software": versions(SOFTWARE),
        "artefacts": artefacts,
        "rows": dict(rows),
    }


# -- the whole analysis --------------------------------------------------------------------------------
def load_source(
    db: str | Engine | None, slug: str | None, *, export: Path | None = None, aliases: Sequence[str] = ()
) -> Source:
    """The study and its tables from ``export`` (a zip or folder) if given, else from the database ``db``.

    ``slug`` (or one of ``aliases``) must name the study; for an export it may be None (the export's own).

    Raises:
        AnalysisError: the database or export cannot be read, or the study is not there.
    """
    if export is not None:
        try:
            study, frames = read_export(export)
        except ExportError as exc:
            raise AnalysisError(str(exc)) from None
        if slug is not None and study["slug"] not in (slug, *aliases):
            raise AnalysisError(f"the export {export} holds study {study['slug']!r}, not {slug!r}")
        return Source(study, frames, f"export {export}")
    assert db is not None and slug is not None
    try:
        engine = open_database(db) if isinstance(db, str) else db
    except DatabaseError as exc:
        raise AnalysisError(str(exc)) from None
    try:
        with read_snapshot(engine) as conn:
            row = find_study(conn, slug, aliases)
            frames = tables(conn, row.id)
    except (DatabaseError, LookupError) as exc:
        raise AnalysisError(str(exc)) from None
    except DBAPIError as exc:  # the database went away, or refused a read, half-way
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig is not None else type(exc).__name__
        raise AnalysisError(f"cannot read {redact(engine.url)}: {reason}") from None
    finally:
        if isinstance(db, str):
            engine.dispose()
    return Source(dict(row._mapping), frames, redact(engine.url), engine.url)


def _task(definition: StudyDefinition | None) -> Task:
    """The study's task (the default one when the stored definition no longer validates)."""
    return task_named(definition.task) if definition is not None else default_task()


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


@dataclass
class Prepared:
    """The definition, conditions and measures of a source: what the statistics need."""

    definition: StudyDefinition | None
    conditions: list[str]
    trials: pd.DataFrame
    predictions: pd.DataFrame
    measures: pd.DataFrame
    problems: list[str]


def prepare(source: Source, metric: str) -> Prepared:
    """The study definition (if it still validates), its conditions and every measure of ``source``."""
    problems: list[str] = []
    try:
        definition: StudyDefinition | None = load_study(source.study["definition_yaml"])
    except StudyDefinitionError as exc:
        definition = None
        problems.append(f"the stored study definition no longer validates ({exc}); conditions taken from the data")
    frames = source.frames
    conditions = _conditions(definition, frames)
    trials = trial_measures(frames, definition=definition)
    table = measures(frames, metric, trials=trials, definition=definition)
    problems += _problems(frames, table, conditions, source.study["slug"])
    return Prepared(definition, conditions, trials, prediction_measures(frames, metric), table, problems)


def run_pilot(
    source: Source, metric: str = "l1"
) -> tuple[AnalysisPlan, list[str], pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """What ``ioda power`` needs of a pilot: its plan, conditions, trial, prediction and cell measures.

    Raises:
        AnalysisError: the study declares no analysis plan.
    """
    ready = prepare(source, metric)
    if ready.definition is None or ready.definition.analysis is None:
        slug = source.study["slug"]
        raise AnalysisError(
            f"study {slug!r} declares no analysis plan (analysis: primary, contrasts) to compute power for"
        )
    return ready.definition.analysis, ready.conditions, ready.trials, ready.predictions, ready.measures


def analyze(
    db: str | Engine | None,
    slug: str | None,
    out: Path,
    *,
    metric: str = "l1",
    export: Path | None = None,
    aliases: Sequence[str] = (),
) -> Analysis:
    """Analyse study ``slug`` of database ``db`` (a URL or an engine), or of ``export``, into the folder ``out``.

    Args:
        db: a SQLAlchemy URL (SQLite or PostgreSQL) or an engine on the study database; ignored with ``export``.
        slug: the study's slug (with ``export``, None takes the export's study).
        out: the output folder; replaced as a whole when the analysis is written, left alone when it fails.
        metric: the distance d of the prediction error: ``l1`` (default), ``l2`` or ``linf``.
        export: an admin export, zipped or unzipped, to read instead of the database.
        aliases: other names the study may have in the database (the slug its shipped file declares).

    Raises:
        AnalysisError: the input cannot be read, the study is not in it, ``metric`` is unknown, or ``out``
            holds something other than an earlier analysis.
    """
    started = time.perf_counter()
    if metric not in METRICS:
        raise AnalysisError(f"unknown distance {metric!r}; expected one of {', '.join(METRICS)}")
    source = load_source(db, slug, export=export, aliases=aliases)
    study, frames = source.study, source.frames
    ready = prepare(source, metric)
    definition, conditions, problems = ready.definition, ready.conditions, ready.problems
    trials, predictions, table = ready.trials, ready.predictions, ready.measures
    summary = summarise(table, trials, conditions, metric)
    results = run_statistics(table, trials, conditions, predictions, definition)
    plan = definition.analysis if definition is not None else None
    flow = participant_flow(frames["participants"], frames["events"], table, conditions, plan.primary if plan else None)
    results = {"participant_flow": flow, **results}
    book = codebook(list(table.columns), definition, metric)
    try:
        with staged(out) as work:
            counts = write_tables(frames, work / "tables")
            (work / "study.yaml").write_text(study["definition_yaml"])
            trials.to_csv(work / "trial_measures.csv", index=False)
            predictions.to_csv(work / "prediction_measures.csv", index=False)
            table.to_csv(work / "measures.csv", index=False)
            pd.DataFrame(book).to_csv(work / "codebook.csv", index=False)
            write_json(work / "measures.json", summary | {"codebook": book})
            write_json(work / "stats.json", results)
            drawn = {
                "trajectories": figures.trajectories(frames, trials, conditions, _task(definition)),
                "conditions": figures.conditions(table, trials, conditions),
                "alignment": figures.alignment(table, conditions, results["alignment"]),
                "order_effects": figures.order_effects(table, trials, conditions),
            }
            paths = {name: figures.save(fig, work / "figures" / f"{name}.png") for name, fig in drawn.items()}
            result = Analysis(
                out=out,
                study={k: v for k, v in study.items() if k != "definition_yaml"},
                definition=definition,
                conditions=conditions,
                tables=frames,
                trials=trials,
                predictions=predictions,
                measures=table,
                summary=summary,
                stats=results,
                codebook=book,
                provenance=provenance(source.where, study, definition, counts),
                figures=paths,
                problems=problems,
            )
            from analysis.report import write_report

            write_report(result, study["definition_yaml"], work / "report.html")
    except OutputError as exc:
        raise AnalysisError(str(exc)) from None
    result.figures = {name: out / "figures" / path.name for name, path in paths.items()}
    result.report = out / "report.html"
    result.seconds = time.perf_counter() - started
    return result
