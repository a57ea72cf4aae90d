"""MATLAB ``.mat`` reading with user-facing errors (shared by the dataset and the initialization readers)."""
from __future__ import annotations

from pathlib import Path

from bench.errors import InputError


def load_mat(path: str | Path, what: str = ".mat file", variables: list[str] | None = None) -> dict:
    """``scipy.io.loadmat(path)`` (only ``variables`` if given: skips e.g. the 480x640x3 ``vertmap`` of real
    metas); :class:`InputError` naming ``path`` if it is missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, f"{what} not found")
    import scipy.io

    try:
        return scipy.io.loadmat(str(path), variable_names=variables)
    except Exception as exc:  # scipy raises several types (ValueError, MatReadError, TypeError...) on bad files
        raise InputError(path, f"corrupt or unreadable .mat file ({type(exc).__name__}: {exc})") from None


def mat_field(mat: dict, path: str | Path, name: str):
    """``mat[name]``; :class:`InputError` naming the file and field if it is absent."""
    if name not in mat:
        raise InputError(path, "missing", field=name)
    return mat[name]
