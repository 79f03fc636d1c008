"""The study's measures, per teleop trial and per participant × condition, from the tidy tables.

Per teleop trial (:func:`trial_measures`): task success recomputed from the logged positions (every
subgoal reached, in any order, then the goal, with the task's tolerances), completion time, path
length and the share of OOD steps.

Per participant × condition (:func:`measures`), the unit of the within-subjects statistics:

- ``success_rate``: share of the condition's completed teleop trials that succeeded;
- ``completion_time_s``: mean time to success over the successful trials (undefined without one);
- ``trial_time_s``: mean time steered to the trial's end, success or time limit (the trial's ``steering_s``,
  without countdown and pause; the last step's simulation time for databases before migration 0002);
- ``path_length``: mean path length of the robot per trial (metres);
- ``ood_fraction``: OOD steps over all teleop steps of the condition;
- ``prediction_error``: mean over the condition's prediction trials of d(W(s), actual), the paper's
  expectation alignment: W(s) is the participant's clicked prediction, actual where the robot was
  ``steps_ahead`` steps later under the condition; d is L1 unless another metric is asked for;
- ``likert_<item>``: the block questionnaire's Likert answers;
- ``<tlx>_raw``: raw NASA-TLX, the unweighted mean of the six subscales (0-100, higher = more
  workload; ``performance`` runs from perfect to failure as in the original), and each subscale as
  ``<tlx>_<subscale>``;
- ``scale_<composite>``: a composite scale of the study's analysis plan, the mean of its Likert items
  with reverse-coded items scored ``points + 1 − answer``;
- ``final_<item>``: the final questionnaire's Likert answers, one per participant (the same on each of
  their rows; they do not vary by condition and get no within-subjects test).

The study's task adds its own per-trial measures (``Task.measures``: for plant watering the water per pot, the
share of pots watered and the water spilled, recomputed from the logged tilt and positions), averaged over the
condition's completed trials like the others.

A trial that never ended (the participant left mid-trial) is counted in ``n_incomplete`` and left out.
Practice trials (kind ``practice``) are never measured. :func:`prediction_measures` gives the
prediction error of each prediction, the rows of its mixed model.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from policies.tasks import Measure, Task, default_task, names, task_named
from study.definition import TLX_SUBSCALES, LikertItem, StudyDefinition

__all__ = [
    "ALL_MEASURES",
    "KEY",
    "MEASURES",
    "METRICS",
    "Measure",
    "distance",
    "measure_columns",
    "measures",
    "prediction_errors",
    "prediction_measures",
    "trial_measures",
]

KEY = ("participant_id", "condition")
METRICS = ("l1", "l2", "linf")


MEASURES: dict[str, Measure] = {
    "success_rate": Measure(
        "task success",
        "share of trials (0-1)",
        "higher",
        "share of the condition's completed teleop trials in which the logged path reached every subgoal "
        "(any order), then the goal, within the task's tolerances (recomputed from the positions)",
    ),
    "completion_time_s": Measure(
        "completion time (successful trials)",
        "s",
        "lower",
        "mean simulation time from the trial's first step to the goal, over the condition's successful trials "
        "(undefined without one)",
    ),
    "trial_time_s": Measure(
        "time to the trial's end",
        "s",
        "lower",
        "mean time steered per trial, to success or the time limit (countdown and pauses excluded)",
    ),
    "path_length": Measure("path length", "m", "lower", "mean length of the robot's path per teleop trial"),
    "ood_fraction": Measure(
        "OOD steps",
        "share of steps (0-1)",
        "lower",
        "teleop steps the detector flagged out of distribution, over all the condition's teleop steps",
    ),
    "prediction_error": Measure(
        "prediction error d(W(s), actual)",
        "m",
        "lower",
        "mean distance (L1 unless --metric says otherwise) between the participant's clicked prediction and "
        "where the robot was steps_ahead steps later under the condition: the paper's expectation alignment",
    ),
}
"""The task and alignment measures of every study; questionnaire columns are added per study (see
:func:`measure_columns`), and each task's own measures (:data:`TASK_MEASURES`)."""
TASK_MEASURES: dict[str, Measure] = {name: m for t in names() for name, m in task_named(t).measures.items()}
"""Every registered task's own measures (their names are distinct across tasks)."""
ALL_MEASURES: dict[str, Measure] = MEASURES | TASK_MEASURES


def distance(dx: np.ndarray, dy: np.ndarray, metric: str = "l1") -> np.ndarray:
    """d between two points on the plane from their differences per axis: ``l1``, ``l2`` or ``linf``."""
    dx, dy = np.abs(np.asarray(dx, float)), np.abs(np.asarray(dy, float))
    if metric == "l1":
        return dx + dy
    if metric == "l2":
        return np.hypot(dx, dy)
    if metric == "linf":
        return np.maximum(dx, dy)
    raise ValueError(f"unknown distance {metric!r}; expected one of {', '.join(METRICS)}")


TRIAL_COLUMNS = (
    "participant_id",
    "trial_id",
    "condition",
    "block",
    "position",
    "layout_index",
    "outcome",
    "complete",
    "success",
    "completion_time_s",
    "trial_time_s",
    "path_length",
    "n_steps",
    "n_ood",
    "ood_fraction",
)


def _task_and_spec(definition: StudyDefinition | None, spec: Any, task: Task | None) -> tuple[Task, Any]:
    """The study's task (default: the default task) and its spec at the study's pace (its tolerances, its flow)."""
    task = task or (task_named(definition.task) if definition is not None else default_task())
    if spec is None:
        spec = task.spec_at(definition.step_length) if definition is not None else task.spec
    return task, spec


def trial_measures(
    tables: Mapping[str, pd.DataFrame],
    spec: Any = None,
    definition: StudyDefinition | None = None,
    task: Task | None = None,
) -> pd.DataFrame:
    """One row per teleop trial (columns :data:`TRIAL_COLUMNS`, then the task's own); ``position`` is the block's.

    ``success`` is recomputed from the logged states by the task's success test; ``outcome`` is what the platform
    logged (``success``, ``timeout``, or empty for a trial that never ended). The task is the definition's (default:
    the default task), ``spec`` its numbers at the study's pace.
    """
    task, spec = _task_and_spec(definition, spec, task)
    state = list(task.state_names)
    following = [f"next_{n}" for n in state]
    own = list(task.measures)
    trials = tables["trials"]
    trials = trials[trials["kind"] == "teleop"]
    steps = tables["steps"]
    steps = steps[steps["trial_kind"] == "teleop"].sort_values(["trial_id", "t"])
    by_trial = {tid: g for tid, g in steps.groupby("trial_id", sort=False)}
    rows = []
    for tr in trials.itertuples(index=False):
        g = by_trial.get(tr.trial_id)
        n = 0 if g is None else len(g)
        row: dict[str, Any] = {
            "participant_id": tr.participant_id,
            "trial_id": tr.trial_id,
            "condition": tr.condition,
            "block": tr.block,
            "position": None if pd.isna(tr.block) else int(tr.block) + 1,
            "layout_index": tr.layout_index,
            "outcome": tr.outcome,
            "complete": not pd.isna(tr.outcome),
            "n_steps": n,
        }
        if n:
            before = g[state].to_numpy(float)
            after = g[following].to_numpy(float)
            listed = json.loads(tr.subgoals) if isinstance(tr.subgoals, str) else []
            # The task fills a layout's defaults (a pot's volume may be given or not), so the rows are alike.
            _, goal, subgoals = task.layout_arrays([tr.start_x, tr.start_y], [tr.goal_x, tr.goal_y], listed)
            hit = task.success_step(after, np.array([tr.start_x, tr.start_y], float), goal, subgoals, spec)
            sim_time = g["sim_time"].to_numpy(float)
            steered = getattr(tr, "steering_s", None)
            ood = g["ood"].fillna(False).to_numpy(bool)
            row |= {
                "success": hit is not None,
                "completion_time_s": sim_time[hit] if hit is not None else np.nan,
                "trial_time_s": sim_time[-1] if pd.isna(steered) else float(steered),
                "path_length": float(np.linalg.norm(task.positions(after) - task.positions(before), axis=1).sum()),
                "n_ood": int(ood.sum()),
                "ood_fraction": float(ood.mean()),
            }
            row |= task.trial_measures(after, subgoals, spec)
        else:
            row |= {"success": False, "completion_time_s": np.nan, "trial_time_s": np.nan}
            row |= {"path_length": np.nan, "n_ood": 0, "ood_fraction": np.nan} | dict.fromkeys(own, np.nan)
        rows.append(row)
    out = pd.DataFrame(rows, columns=[*TRIAL_COLUMNS, *own])
    for col in ("participant_id", "trial_id", "block", "position", "layout_index", "n_steps", "n_ood"):
        out[col] = out[col].astype("Int64")
    out["success"], out["complete"] = out["success"].astype(bool), out["complete"].astype(bool)
    return out


def prediction_errors(predictions: pd.DataFrame, metric: str = "l1") -> pd.Series:
    """d(W(s), actual) of each prediction: the click against where the robot really was."""
    return pd.Series(
        distance(
            predictions["clicked_x"] - predictions["true_x"], predictions["clicked_y"] - predictions["true_y"], metric
        ),
        index=predictions.index,
        name="prediction_error",
    )


def _orders(participants: pd.DataFrame) -> dict[int, list[str]]:
    out = {}
    for pid, order in zip(participants["participant_id"], participants["condition_order"], strict=True):
        if isinstance(order, str) and order:
            out[int(pid)] = order.split(",")
    return out


def _questionnaire(answers: pd.DataFrame) -> pd.DataFrame:
    """Block questionnaires as one row per participant × condition: Likert items and raw NASA-TLX."""
    block = answers[(answers["questionnaire"] == "after_block") & answers["value_number"].notna()]
    block = block[block["condition"].notna()]
    if block.empty:
        return pd.DataFrame(columns=list(KEY))
    item, _, sub = block["item_id"].str.partition(".").T.values
    is_tlx = pd.Series([s in TLX_SUBSCALES for s in sub], index=block.index)
    columns = np.where(is_tlx, [f"{i}_{s}" for i, s in zip(item, sub, strict=True)], "likert_" + block["item_id"])
    wide = (
        block.assign(column=columns)
        .pivot_table(index=list(KEY), columns="column", values="value_number", aggfunc="mean")
        .reset_index()
    )
    wide.columns.name = None
    for name in sorted({i for i, t in zip(item, is_tlx, strict=True) if t}):
        subs = [f"{name}_{s}" for s in TLX_SUBSCALES]
        # the raw TLX is the mean of all six subscales; a block missing one has no score
        wide[f"{name}_raw"] = wide[subs].mean(axis=1, skipna=False) if set(subs) <= set(wide) else np.nan
    return wide


def _scales(wide: pd.DataFrame, definition: StudyDefinition | None) -> pd.DataFrame:
    """The analysis plan's composite scales: the mean of their items, reverse-coded ones flipped (all items needed)."""
    if definition is None or definition.analysis is None:
        return wide
    likert = {q.id: q for q in definition.questionnaires.after_block if isinstance(q, LikertItem)}
    for comp in definition.analysis.composites:
        columns = [f"likert_{i}" for i in comp.items]
        if not set(columns) <= set(wide):
            wide[comp.column] = np.nan
            continue
        scored = [
            likert[i].points + 1 - wide[c] if likert[i].reverse else wide[c]
            for i, c in zip(comp.items, columns, strict=True)
        ]
        wide[comp.column] = pd.concat(scored, axis=1).mean(axis=1, skipna=False)
    return wide


def _final(answers: pd.DataFrame) -> pd.DataFrame:
    """The final questionnaire's numeric answers, one row per participant, columns ``final_<item>``."""
    final = answers[(answers["questionnaire"] == "final") & answers["value_number"].notna()]
    if final.empty:
        return pd.DataFrame(columns=["participant_id"])
    wide = final.assign(column="final_" + final["item_id"].str.replace(".", "_", regex=False)).pivot_table(
        index="participant_id", columns="column", values="value_number", aggfunc="mean"
    )
    wide.columns.name = None
    return wide.reset_index()


def prediction_measures(tables: Mapping[str, pd.DataFrame], metric: str = "l1") -> pd.DataFrame:
    """One row per prediction under a condition: its error, the prediction trial (``layout_index``), its place
    in the prediction phase (``trial_number``, from 0) and the condition's ``position`` in the participant's order."""
    predictions = tables["predictions"]
    predictions = predictions[predictions["condition"].notna()]
    orders = _orders(tables["participants"])
    out = predictions[["participant_id", "prediction_id", "condition", "layout_index", "trial_number"]].copy()
    out["position"] = pd.array(
        [
            orders[int(p)].index(c) + 1 if c in orders.get(int(p), ()) else pd.NA
            for p, c in zip(out["participant_id"], out["condition"], strict=True)
        ],
        dtype="Int64",
    )
    out["prediction_error"] = prediction_errors(predictions, metric)
    return out.reset_index(drop=True)


def measures(
    tables: Mapping[str, pd.DataFrame],
    metric: str = "l1",
    spec: Any = None,
    trials: pd.DataFrame | None = None,
    definition: StudyDefinition | None = None,
) -> pd.DataFrame:
    """One row per participant × condition with data (see the module's docstring for the columns).

    Rows are ordered by participant, then by the participant's condition order; ``position`` is the
    condition's place in that order (1 = first block), ``status`` the participant's. ``trials``, if the
    caller has them already, are :func:`trial_measures` of the same tables; ``definition`` gives the
    composite scales and reverse-coded items of its analysis plan.
    """
    distance(np.zeros(1), np.zeros(1), metric)  # an unknown metric fails before any work
    if trials is None:
        trials = trial_measures(tables, spec, definition)
    done = trials[trials["complete"]]
    own = {name: (name, "mean") for name in trials.columns if name in TASK_MEASURES}
    task = done.groupby(list(KEY)).agg(
        n_trials=("trial_id", "size"),
        n_success=("success", "sum"),
        success_rate=("success", "mean"),
        completion_time_s=("completion_time_s", "mean"),
        trial_time_s=("trial_time_s", "mean"),
        path_length=("path_length", "mean"),
        n_steps=("n_steps", "sum"),
        n_ood=("n_ood", "sum"),
        **own,
    )
    task["ood_fraction"] = (task["n_ood"] / task["n_steps"].where(task["n_steps"] > 0)).astype(float)
    task["n_incomplete"] = trials[~trials["complete"]].groupby(list(KEY)).size()
    task = task.drop(columns=["n_steps", "n_ood"]).reset_index()
    predictions = tables["predictions"]
    predictions = predictions[predictions["condition"].notna()]
    alignment = (
        predictions.assign(prediction_error=prediction_errors(predictions, metric))
        .groupby(list(KEY))
        .agg(n_predictions=("prediction_id", "size"), prediction_error=("prediction_error", "mean"))
        .reset_index()
    )
    out = task.merge(alignment, on=list(KEY), how="outer")
    out = out.merge(_scales(_questionnaire(tables["answers"]), definition), on=list(KEY), how="outer")
    if out.empty:
        return out.reindex(columns=measure_columns(out))
    people = tables["participants"].set_index("participant_id")
    orders = _orders(tables["participants"])
    out["participant_id"] = out["participant_id"].astype(int)
    out["position"] = [
        orders[p].index(c) + 1 if c in orders.get(p, ()) else pd.NA
        for p, c in zip(out["participant_id"], out["condition"], strict=True)
    ]
    out["status"] = out["participant_id"].map(people["status"]) if "status" in people else pd.NA
    for col in ("n_trials", "n_success", "n_incomplete", "n_predictions"):
        out[col] = out[col].fillna(0).astype(int)
    out["position"] = out["position"].astype("Int64")
    out = out.merge(_final(tables["answers"]).astype({"participant_id": int}), on="participant_id", how="left")
    out = out.sort_values(["participant_id", "position", "condition"], na_position="last", ignore_index=True)
    return out.reindex(columns=measure_columns(out))


def measure_columns(frame: pd.DataFrame | Sequence[str]) -> list[str]:
    """The measures table's columns in their order: keys and counts, task measures, alignment, questionnaires."""
    have = list(frame.columns) if isinstance(frame, pd.DataFrame) else list(frame)
    head = [*KEY, "position", "status", "n_trials", "n_success", "n_incomplete", "n_predictions", *MEASURES]
    head += [c for c in TASK_MEASURES if c in have]
    likert = sorted(c for c in have if c.startswith("likert_"))
    scales = sorted(c for c in have if c.startswith("scale_"))
    final = sorted(c for c in have if c.startswith("final_"))
    known = {*head, *likert, *scales, *final}
    tlx = sorted(c for c in have if c not in known)
    raw = [c for c in tlx if c.endswith("_raw")]
    return head + likert + scales + raw + [c for c in tlx if c not in raw] + final
