"""The shipped artefacts (checkpoints, histories, detectors), their manifest and their checks.

Layout: ``policies/artefacts/manifest.json`` and one folder per variant holding ``policy.zip``
(a stable-baselines3 SAC checkpoint), ``history.npz`` (D) and ``deep_svdd.npz``. Every file is
checked against the manifest's sha256 before it is used.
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

from policies.envs import VARIANTS, Variant

# IODA_ARTEFACTS points a run (or a test) at another artefact folder with the same layout.
ARTEFACTS_DIR = Path(os.environ.get("IODA_ARTEFACTS") or Path(__file__).resolve().parent / "artefacts")
MANIFEST_NAME = "manifest.json"
FILES = {"policy": "policy.zip", "history": "history.npz", "detector": "deep_svdd.npz"}
_LIBRARIES = ("stable-baselines3", "torch", "gymnasium", "numpy", "scipy")


class ArtefactError(Exception):
    """A missing, corrupt or mismatched artefact; the message says which and what to run."""


def check_variant(variant: str) -> Variant:
    if variant not in VARIANTS:
        raise ArtefactError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
    return variant  # type: ignore[return-value]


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

    def file(self, variant: str, kind: str) -> Path:
        return self.root / check_variant(variant) / FILES[kind]

    def entry(self, variant: str, kind: str) -> dict[str, Any]:
        entry = self.data["variants"].get(check_variant(variant), {}).get(kind)
        if entry is None:
            raise ArtefactError(f"no {kind} for variant {variant!r} in {self.path}; run `{_remedy(variant, kind)}`")
        return dict(entry)

    def record(self, variant: str, kind: str, info: dict[str, Any]) -> None:
        """Hash the file, store ``info`` under the variant, and write the manifest back atomically.

        The manifest is re-read under a lock first: two trainings finishing together must not
        overwrite each other's entries.
        """
        path = self.file(variant, kind)
        entry = {"file": str(path.relative_to(self.root)), "sha256": sha256(path), **info}
        self.root.mkdir(parents=True, exist_ok=True)
        with (self.root / ".manifest.lock").open("w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            self.data = json.loads(self.path.read_text()) if self.path.exists() else {"variants": {}}
            self.data["variants"].setdefault(variant, {})[kind] = entry
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self.data, indent=2, sort_keys=True) + "\n")
            tmp.replace(self.path)

    def verified(self, variant: str, kind: str) -> Path:
        """The artefact's path once it exists and matches its recorded sha256."""
        entry = self.entry(variant, kind)
        path = self.root / entry["file"]
        if not path.exists():
            raise ArtefactError(f"missing artefact {path}; run `{_remedy(variant, kind)}`")
        digest = sha256(path)
        if digest != entry["sha256"]:
            raise ArtefactError(
                f"corrupt artefact {path}: sha256 {digest[:12]}… does not match the manifest's {entry['sha256'][:12]}…"
            )
        return path


def _remedy(variant: str, kind: str) -> str:
    command = {"policy": "train", "history": "rollouts", "detector": "fit-ood"}[kind]
    return f"ioda {command} --variant {variant}"
