"""The codebook of ``measures.csv``: every column's unit, direction and definition; every questionnaire item's
prompt, scale points, anchors and coding; the composite scales and their items.

Written as ``codebook.csv`` (one row per column) and shown in the report.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from analysis.measures import ALL_MEASURES, KEY
from study.definition import LikertItem, NasaTlxItem, StudyDefinition

__all__ = ["CODEBOOK_COLUMNS", "codebook"]

CODEBOOK_COLUMNS = ("column", "kind", "unit", "better", "definition", "prompt", "scale", "reverse_coded", "items")
_BOOK = {
    "participant_id": ("key", "", "", "the participant (database id)"),
    "condition": ("key", "", "", "the condition (never shown to the participant, who sees blind labels)"),
    "position": ("design", "block, from 1", "", "the condition's place in the participant's order (Latin square)"),
    "status": ("design", "", "", "the participant's status: active, completed or abandoned"),
    "n_trials": ("count", "trials", "", "completed teleop trials under the condition (practice trials excluded)"),
    "n_success": ("count", "trials", "", "of those, the successful ones"),
    "n_incomplete": ("count", "trials", "", "teleop trials that never ended (the participant left mid-trial)"),
    "n_predictions": ("count", "predictions", "", "prediction trials under the condition"),
}
_TLX = "0-100 in steps of 5; the raw NASA-TLX (Hart & Staveland 1988), no pairwise weighting"


def _row(column: str, kind: str, unit: str, better: str, definition: str, **extra: Any) -> dict[str, Any]:
    blank = dict.fromkeys(CODEBOOK_COLUMNS, "")
    return blank | {"column": column, "kind": kind, "unit": unit, "better": better, "definition": definition} | extra


def _likert(item: LikertItem, column: str, where: str) -> dict[str, Any]:
    coding = "reverse-coded: scored points + 1 − answer in composites" if item.reverse else "as answered"
    return _row(
        column,
        f"Likert item ({where})",
        f"1-{item.points}",
        "lower" if item.reverse else "higher (more agreement)",
        f"the participant's answer ({coding}){'; one per participant' if where == 'final' else ''}",
        prompt=item.prompt,
        scale=f"{item.points} points: 1 = {item.low} … {item.points} = {item.high}",
        reverse_coded="yes" if item.reverse else "no",
    )


def _questionnaires(definition: StudyDefinition) -> list[dict[str, Any]]:
    rows = []
    for where, items in (("block", definition.questionnaires.after_block), ("final", definition.questionnaires.final)):
        prefix = "likert_" if where == "block" else "final_"
        for item in items:
            if isinstance(item, LikertItem):
                rows.append(_likert(item, f"{prefix}{item.id}", where))
            elif isinstance(item, NasaTlxItem):
                stem = item.id if where == "block" else f"final_{item.id}"
                rows.append(_row(f"{stem}_raw", "NASA-TLX", "0-100", "lower", f"mean of the six subscales; {_TLX}"))
                for sub in item.subscales():
                    low, high = sub.anchors
                    rows.append(
                        _row(
                            f"{stem}_{sub.subscale}",
                            "NASA-TLX subscale",
                            "0-100",
                            "lower",
                            f"{sub.title}; {_TLX}",
                            prompt=sub.prompt,
                            scale=f"21 points, 0 = {low} … 100 = {high}",
                        )
                    )
    if definition.analysis is not None:
        likert = {q.id: q for q in definition.questionnaires.after_block if isinstance(q, LikertItem)}
        for comp in definition.analysis.composites:
            points = likert[comp.items[0]].points
            flipped = [i for i in comp.items if likert[i].reverse]
            rows.append(
                _row(
                    comp.column,
                    "composite scale",
                    f"1-{points}",
                    "higher",
                    f"{comp.label or comp.id}: mean of its items, reverse-coded ones flipped; missing if any item is",
                    reverse_coded=", ".join(flipped) or "none",
                    items=", ".join(comp.items),
                )
            )
    return rows


def codebook(columns: Sequence[str], definition: StudyDefinition | None, metric: str = "l1") -> list[dict[str, Any]]:
    """One entry per column of ``measures.csv`` (in its order); a column the study does not describe says so."""
    known = {r["column"]: r for r in (_questionnaires(definition) if definition is not None else [])}
    for name, m in ALL_MEASURES.items():
        definition_text = m.definition.replace("L1 unless --metric says otherwise", f"{metric.upper()} here")
        kind = "alignment" if name == "prediction_error" else "task"
        known[name] = _row(name, kind, m.unit, m.better, definition_text)
    for name, (kind, unit, better, text) in _BOOK.items():
        known[name] = _row(name, kind, unit, better, text)
    rows = []
    for column in [*KEY, *[c for c in columns if c not in KEY]]:
        rows.append(
            known.get(column) or _row(column, "unknown", "", "", "not described by the stored study definition")
        )
    return rows
