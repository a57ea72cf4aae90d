"""Dataset readers (YCB-Video layout) and the choice of the data root."""

from __future__ import annotations

from pathlib import Path

from bench.datasets.ycbv import Frame, GTObject, YCBVideo
from bench.errors import InputError

__all__ = ["Frame", "GTObject", "YCBVideo", "resolve_data_root"]


def resolve_data_root(path: str | Path | None) -> Path:
    """The dataset root to use: ``path`` if given (must be a directory), else the embedded synthetic default
    (``bench.synth.ensure_default_dataset()``, generated into the cache on first use)."""
    if path is not None:
        root = Path(path).expanduser()
        if not root.is_dir():
            raise InputError(root, "data root is not a directory")
        return root
    from bench.synth import ensure_default_dataset

    return Path(ensure_default_dataset())
