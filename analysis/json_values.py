"""Plain JSON from what the analyses and the CLI produce (numpy scalars, NaN, pandas' missing values).

Light on purpose: every ``--json`` CLI command uses it, and none should pay for importing pandas or
matplotlib to print a few numbers.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["to_json", "write_json"]


def to_json(value: Any) -> Any:
    """Plain JSON values: numpy scalars as Python numbers, NaN, infinities and pandas' NA as null."""
    if isinstance(value, Mapping):
        return {str(k): to_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_json(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    pd = sys.modules.get("pandas")  # its missing values exist only where pandas is already loaded
    if pd is not None and (value is pd.NA or value is pd.NaT):
        return None
    return value


def write_json(path: Path, value: Any) -> None:
    path.write_text(json.dumps(to_json(value), indent=2, allow_nan=False) + "\n")
