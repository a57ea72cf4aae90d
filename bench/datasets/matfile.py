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
        if variables is not None:
            _check_sizes(path, scipy.io.whosmat(str(path)), variables)
        return scipy.io.loadmat(str(path), variable_names=variables)
    except InputError:
        raise
    except Exception as exc:  # scipy raises several types (ValueError, MatReadError, TypeError...) on bad files
        raise InputError(path, f"corrupt or unreadable .mat file ({type(exc).__name__}: {exc})") from None


MAX_MAT_ELEMENTS = 1_000_000
"""Most elements of a variable read from a ``.mat`` file (8 MB of float64; a meta file's ``poses`` of 1000
objects are 12000): a larger one (a damaged or hostile file whose few compressed bytes expand to gigabytes) is
refused from its header, before anything is allocated."""


def _check_sizes(path: Path, listed, variables: list[str]) -> None:
    for name, shape, _ in listed:
        if name in variables:
            n = 1
            for d in shape:
                n *= int(d)
            if n > MAX_MAT_ELEMENTS:
                raise InputError(
                    path,
                    f"shape {tuple(shape)} ({n} elements) is larger than any valid file's (at most {MAX_MAT_ELEMENTS})",
                    field=name,
                )


def mat_field(mat: dict, path: str | Path, name: str):
    """``mat[name]``; :class:`InputError` naming the file and field if it is absent."""
    if name not in mat:
        raise InputError(path, "missing", field=name)
    return mat[name]
