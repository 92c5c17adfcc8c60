"""One exception type per domain, each carrying the file or field it is about.

The CLI turns any `TinyPoseError` into a one-line message and a non-zero exit code; anything else is a bug
and keeps its traceback.
"""

from __future__ import annotations


class TinyPoseError(Exception):
    """Base class of every error a user can cause (bad file, bad flag, bad request)."""


class ConfigError(TinyPoseError):
    """A configuration value or override is invalid."""


class CheckpointError(TinyPoseError):
    """A checkpoint or ONNX file is missing, corrupt or of a foreign format."""

    def __init__(self, path: object, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = path


class DatasetError(TinyPoseError):
    """A dataset file is missing or malformed; names the file and, where known, the field."""

    def __init__(self, path: object, message: str, field: str | None = None) -> None:
        where = f"{path}" + (f" [{field}]" if field else "")
        super().__init__(f"{where}: {message}")
        self.path = path
        self.field = field
