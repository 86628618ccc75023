"""Typed errors of the motion prior. Messages say what was wrong, where, and what to do."""

from __future__ import annotations

from pathlib import Path


class EgoPriMoError(Exception):
    """Base class of the project's own errors."""


class FileFormatError(EgoPriMoError, ValueError):
    """A file the project reads is malformed; names the file and the field."""

    def __init__(self, path: str | Path | None, field: str, problem: str):
        self.path = str(path) if path is not None else "<in memory>"
        self.field = field
        self.problem = problem
        super().__init__(f"{self.path}: field '{field}': {problem}")


class ClipFormatError(FileFormatError):
    """A clip (.npz) breaks the canonical clip format."""


class ManifestError(FileFormatError):
    """A dataset manifest.json is missing or malformed."""


class StatsFormatError(FileFormatError):
    """A normalisation-statistics file is malformed or of an unknown version."""


class SourceFormatError(FileFormatError):
    """A source file given to an importer (AMASS, HumanML3D, Nymeria) is unusable."""


class CheckpointError(FileFormatError):
    """A model checkpoint folder is missing a file, of an unknown version, or does not fit its config."""


class SceneFileError(FileFormatError):
    """A scene file (JSON, engine.scene_file) is missing or malformed, or its objects do not fit the world."""
