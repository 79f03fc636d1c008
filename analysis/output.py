"""The output folder, written as a whole or not at all.

:func:`staged` hands out a fresh folder beside ``out``; when the block ends without an error, that
folder replaces ``out`` (an earlier run's files go with the old folder, so a re-run never leaves a
stale ``stats.json`` beside new files); when it raises, the new folder is removed and ``out`` is left
as it was. A folder that holds something other than an earlier analysis is never replaced.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["MARKER", "OutputError", "staged"]

MARKER = ".ioda-analysis"
"""The file that marks a folder as an analysis output (folders written before it have ``report.html``)."""


class OutputError(Exception):
    """An output folder that cannot be used; one line."""


def _replaceable(out: Path) -> bool:
    return not any(out.iterdir()) or (out / MARKER).exists() or (out / "report.html").exists()


@contextlib.contextmanager
def staged(out: Path) -> Iterator[Path]:
    """A temporary folder that becomes ``out`` when the block succeeds (see the module docstring).

    Raises:
        OutputError: ``out`` is a file, or a folder that is neither empty nor an earlier analysis.
    """
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file, not a folder")
    if out.is_dir() and not _replaceable(out):
        raise OutputError(f"--out {out} holds files of something else (no earlier report.html); give a new folder")
    parent = out.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=parent))
    try:
        yield work
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    (work / MARKER).write_text(f"written by ioda analyze at {dt.datetime.now(dt.UTC).isoformat(timespec='seconds')}\n")
    work.chmod(0o755)  # mkdtemp makes it private; the folder it replaces was not
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=parent))
        out.rename(old / "previous")
    work.rename(out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
