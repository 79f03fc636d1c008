"""The admin export (``GET /admin/studies/{slug}/export``) as the analysis's input, zipped or unzipped.

The export holds the same tidy tables as :func:`analysis.tables.tables` (Parquet keeps their dtypes),
the study's YAML and a manifest, so a collaborator without database access gets the same measures
and statistics as from the database.

Example:
    >>> study, frames = read_export(Path("steering-demo-export.zip"))
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import pandas as pd

from analysis.tables import TABLES, Plans, columns

__all__ = ["ExportError", "read_export"]


class ExportError(Exception):
    """Not a readable study export; one line."""


def _root(folder: Path) -> Path:
    """The folder that holds ``manifest.json``: the given one, or its only subfolder (``unzip -d``)."""
    if (folder / "manifest.json").exists():
        return folder
    inner = [p for p in folder.iterdir() if p.is_dir() and (p / "manifest.json").exists()]
    if len(inner) == 1:
        return inner[0]
    raise ExportError(f"{folder} is not a study export (no manifest.json)")


def _read(path: Path) -> dict[str, bytes]:
    wanted = {"manifest.json", "study.yaml", *(f"{name}.parquet" for name in TABLES)}
    if path.is_dir():
        root = _root(path)
        return {name: (root / name).read_bytes() for name in wanted if (root / name).exists()}
    try:
        with zipfile.ZipFile(path) as zf:
            names = {Path(n).name: n for n in zf.namelist() if Path(n).name in wanted}
            return {short: zf.read(full) for short, full in names.items()}
    except (zipfile.BadZipFile, OSError) as exc:
        raise ExportError(f"cannot read the export {path}: {exc}") from None


def read_export(path: Path) -> tuple[dict[str, Any], dict[str, pd.DataFrame]]:
    """The study (slug, title, YAML, sha256, where it came from) and the tidy tables of an export.

    Raises:
        ExportError: the path is missing, not a zip or folder of an export, or lacks a table or the YAML.
    """
    if not path.exists():
        raise ExportError(f"no export at {path}")
    files = _read(path)
    missing = [n for n in ("manifest.json", "study.yaml", *(f"{t}.parquet" for t in TABLES)) if n not in files]
    if missing:
        raise ExportError(f"{path} is not a complete study export (missing {', '.join(missing)})")
    try:
        manifest = json.loads(files["manifest.json"])
        frames = {name: pd.read_parquet(io.BytesIO(files[f"{name}.parquet"])) for name in TABLES}
    except (ValueError, OSError) as exc:
        raise ExportError(f"cannot read the export {path}: {exc}") from None
    wanted = columns(Plans(files["study.yaml"].decode("utf-8")).task)  # the study's task names the vectors' columns
    for name, frame in frames.items():
        lacking = [c for c in wanted[name] if c not in frame]
        if lacking:
            raise ExportError(f"{path}: {name} lacks the columns {', '.join(lacking)} (an export of another version?)")
        frames[name] = frame[list(wanted[name])]
    meta = manifest.get("study", {})
    study = {
        "slug": meta.get("slug"),
        "title": meta.get("title"),
        "definition_yaml": files["study.yaml"].decode("utf-8"),
        "definition_sha256": meta.get("sha256"),
        "exported_at": manifest.get("exported_at"),
        "export_sha256": hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None,
    }
    return study, frames
