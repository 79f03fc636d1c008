"""The tidy tables as files (CSV and Parquet), and the versions of the software that wrote them.

Example:
    >>> write_tables(tables(conn, study_id), Path("out/analysis/tables"))
    >>> versions(("numpy", "pandas"))
"""

from __future__ import annotations

import importlib.metadata
import itertools
import platform as pyplatform
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO

import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from analysis.tables import empty

__all__ = ["versions", "write_table", "write_tables"]

# the header is written by hand; timestamps come out as "2025-01-31 12:00:00.123456Z"
_CSV = pacsv.WriteOptions(include_header=False, quoting_style="needed")


def write_table(
    name: str, table: pd.DataFrame | Iterable[pd.DataFrame], csv_out: IO[bytes], parquet_out: IO[bytes] | str
) -> tuple[int, list[str]]:
    """Write one table (a frame, or chunks with the same columns) as CSV and as Parquet.

    The CSV has one plain header line, timestamps as ``2025-01-31 12:00:00.123456Z``; neither sink is closed.

    Returns:
        The rows written and the columns.
    """
    chunks = iter([table] if isinstance(table, pd.DataFrame) else table)
    first = next(chunks, None)
    if first is None:
        first = empty(name)
    schema = pa.Schema.from_pandas(first, preserve_index=False)
    count = 0
    csv_out.write((",".join(first.columns) + "\n").encode())  # arrow's own header quotes every name
    with pacsv.CSVWriter(csv_out, schema, write_options=_CSV) as csv, pq.ParquetWriter(parquet_out, schema) as parquet:
        for chunk in itertools.chain([first], chunks):
            arrow = pa.Table.from_pandas(chunk, schema=schema, preserve_index=False)
            csv.write_table(arrow)
            parquet.write_table(arrow)
            count += len(chunk)
    return count, list(first.columns)


def write_tables(tables: Mapping[str, pd.DataFrame | Iterable[pd.DataFrame]], out: Path) -> dict[str, int]:
    """Write each table as ``out/<name>.csv`` and ``out/<name>.parquet``; returns the rows of each."""
    out.mkdir(parents=True, exist_ok=True)
    counts = {}
    for name, table in tables.items():
        with (out / f"{name}.csv").open("wb") as csv:
            counts[name], _ = write_table(name, table, csv, str(out / f"{name}.parquet"))
    return counts


def versions(dists: Sequence[str]) -> dict[str, str]:
    """Python's version and the installed version of each distribution (``unknown`` when not installed)."""
    out = {"python": pyplatform.python_version()}
    for dist in dists:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "unknown"
    return out
