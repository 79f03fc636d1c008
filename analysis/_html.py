"""Small HTML helpers of the report (private to its modules): escaping, numbers, p-values, intervals, tables."""

from __future__ import annotations

import html
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from analysis.measures import ALL_MEASURES


def _e(value: Any) -> str:
    return html.escape(str(value))


def _num(value: Any, digits: int = 3) -> str:
    """A number for a table: ``digits`` significant digits, scientific only for the very small."""
    if value is None or (not isinstance(value, str) and pd.isna(value)):
        return "–"
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        return str(value)
    v = float(value)
    if v == 0:
        return "0"
    if abs(v) < 1e-3:
        return f"{v:.{digits - 1}e}"
    return f"{v:.0f}" if abs(v) >= 10**digits else f"{v:.{digits}g}"


def _p(value: Any) -> str:
    if value is None:
        return "–"
    return "< 0.001" if float(value) < 0.001 else f"{float(value):.3f}"


def _p_is(value: Any) -> str:
    """``p = 0.012`` or ``p < 0.001``, for running text."""
    shown = _p(value)
    return f"p {shown}" if shown.startswith("<") else f"p = {shown}"


def _ci(pair: Sequence[Any] | None, digits: int = 3) -> str:
    if not pair or pair[0] is None or pair[1] is None:
        return "–"
    return f"[{_num(pair[0], digits)}, {_num(pair[1], digits)}]"


def _table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _label(measure: str) -> str:
    m = ALL_MEASURES.get(measure)
    if m is not None:
        return f"{m.label} ({m.unit}; {m.better} is better)"
    if measure.startswith("likert_"):
        return f"Likert: {measure.removeprefix('likert_')} (higher = more agreement; see the codebook)"
    if measure.startswith("scale_"):
        return f"composite scale: {measure.removeprefix('scale_')} (mean of its items; see the codebook)"
    if measure.endswith("_raw"):
        return f"raw NASA-TLX {measure.removesuffix('_raw')} (0-100; lower = less workload)"
    return measure


def _flag(text: str | None) -> str:
    return f'<p class="small">⚠ {_e(text)}</p>' if text else ""


def _list(items: Iterable[Any], cls: str = "tight") -> str:
    entries = "".join(f"<li>{_e(i)}</li>" for i in items)
    return f'<ul class="{cls}">{entries}</ul>' if entries else ""
