"""User-facing input errors: each names the file and the field, and the CLI prints it without a traceback."""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad or missing user input (a file, a field of it, a CLI value).

    ``str(err)`` reads like ``path/to/file.mat: field 'poses': NaN in row 2``.
    """

    def __init__(self, path: str | Path | None, message: str, field: str | None = None):
        self.path = None if path is None else str(path)
        self.field = field
        self.message = message
        parts = []
        if self.path:
            parts.append(self.path)
        if field:
            parts.append(f"field '{field}'")
        parts.append(message)
        super().__init__(": ".join(parts))


class RunFailed(RuntimeError):
    """A run that produced no usable result: no frame succeeded, or ``--on-error fail`` stopped it.

    The CLI prints one line and exits with status 1; finished shards are kept (rerunning resumes).
    """
