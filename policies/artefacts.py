"""The shipped artefacts (checkpoints, histories, detectors), their manifest and their checks.

Layout: ``policies/artefacts/manifest.json`` and one folder per variant (of any task) holding ``policy.zip``
(a stable-baselines3 SAC checkpoint), ``history.npz`` (D) and ``deep_svdd.npz``, for training seed 0,
the policy the study platform runs. Every other training seed ``n`` has the same three files in
``<variant>/seed-<n>/`` and its entries under ``variants.<variant>.seeds.<n>`` of the manifest, so
seed 0's files and entries stay where every reader already finds them. Every file is checked
against the manifest's sha256 before it is used.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

# IODA_ARTEFACTS points a run (or a test) at another artefact folder with the same layout.
ARTEFACTS_DIR = Path(os.environ.get("IODA_ARTEFACTS") or Path(__file__).resolve().parent / "artefacts")
MANIFEST_NAME = "manifest.json"
FILES = {"policy": "policy.zip", "history": "history.npz", "detector": "deep_svdd.npz"}
_LIBRARIES = ("stable-baselines3", "torch", "gymnasium", "numpy", "scipy")


class ArtefactError(Exception):
    """A missing, corrupt or mismatched artefact; the message says which and what to run."""


def check_seed(seed: int) -> int:
    if seed < 0:
        raise ArtefactError(f"a training seed cannot be negative, got {seed}")
    return seed


def check_variant(variant: str) -> str:
    """A training variant of some task (the artefacts are filed by variant)."""
    from policies.tasks import TaskInterfaceError, task_of  # here: a broken task module must not break this import

    try:
        task_of(variant)
    except TaskInterfaceError as exc:
        raise ArtefactError(str(exc)) from None
    return variant


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def library_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for lib in _LIBRARIES:
        try:
            versions[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            versions[lib] = "not installed"
    return versions


class Manifest:
    """Reads and updates ``manifest.json``; one entry per variant and kind of artefact."""

    def __init__(self, root: Path = ARTEFACTS_DIR) -> None:
        self.root = root
        self.path = root / MANIFEST_NAME
        self.data: dict[str, Any] = {"variants": {}}
        if self.path.exists():
            try:
                self.data = json.loads(self.path.read_text())
            except json.JSONDecodeError as exc:
                raise ArtefactError(f"corrupt manifest {self.path}: {exc}") from exc

    def file(self, variant: str, kind: str, seed: int = 0) -> Path:
        folder = self.root / check_variant(variant)
        return (folder if check_seed(seed) == 0 else folder / f"seed-{seed}") / FILES[kind]

    def entry(self, variant: str, kind: str, seed: int = 0) -> dict[str, Any]:
        v, n = check_variant(variant), check_seed(seed)
        entries = self.data["variants"].get(v, {})
        entry = (entries if n == 0 else entries.get("seeds", {}).get(str(n), {})).get(kind)
        if entry is None:
            raise ArtefactError(
                f"no {kind} for variant {variant!r}{_of_seed(n)} in {self.path}; run `{_remedy(variant, kind, n)}`"
            )
        return dict(entry)

    def seeds(self, variant: str) -> list[int]:
        """The training seeds of the variant that have a policy, ascending."""
        entries = self.data["variants"].get(check_variant(variant), {})
        found = [int(n) for n, e in entries.get("seeds", {}).items() if "policy" in e]
        return sorted(([0] if "policy" in entries else []) + found)

    def record(self, variant: str, kind: str, info: dict[str, Any], seed: int = 0) -> None:
        """Hash the file, store ``info`` under the variant and seed, and write the manifest back atomically.

        The manifest is re-read under a lock first: two trainings finishing together must not
        overwrite each other's entries.
        """
        path = self.file(variant, kind, seed)
        entry = {"file": str(path.relative_to(self.root)), "sha256": sha256(path), **info}
        self.update(variant, kind, entry, seed)

    def update(self, variant: str, kind: str, entry: dict[str, Any], seed: int = 0) -> None:
        """Store ``entry`` as it is (its file already hashed), under the lock, atomically."""
        self.root.mkdir(parents=True, exist_ok=True)
        with (self.root / ".manifest.lock").open("w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            self.data = json.loads(self.path.read_text()) if self.path.exists() else {"variants": {}}
            _seed_entries(self.data, variant, seed)[kind] = entry
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self.data, indent=2, sort_keys=True) + "\n")
            tmp.replace(self.path)

    def verified(self, variant: str, kind: str, seed: int = 0) -> Path:
        """The artefact's path once it exists and matches its recorded sha256."""
        entry = self.entry(variant, kind, seed)
        path = self.root / entry["file"]
        if not path.exists():
            raise ArtefactError(f"missing artefact {path}; run `{_remedy(variant, kind, seed)}`")
        digest = sha256(path)
        if digest != entry["sha256"]:
            raise ArtefactError(
                f"corrupt artefact {path}: sha256 {digest[:12]}… does not match the manifest's {entry['sha256'][:12]}…"
            )
        return path


def _seed_entries(data: dict[str, Any], variant: str, seed: int) -> dict[str, Any]:
    """The variant's entries for one seed in the manifest's ``data``, created empty when absent."""
    entries: dict[str, Any] = data["variants"].setdefault(variant, {})
    return entries if seed == 0 else entries.setdefault("seeds", {}).setdefault(str(seed), {})


def _of_seed(seed: int) -> str:
    return "" if seed == 0 else f" seed {seed}"


def _remedy(variant: str, kind: str, seed: int = 0) -> str:
    if kind == "policy":
        return f"ioda train --variant {variant}" + ("" if seed == 0 else f" --seed {seed}")
    command = {"history": "rollouts", "detector": "fit-ood"}[kind]
    return f"ioda {command} --variant {variant} --policy-seeds {seed}"
