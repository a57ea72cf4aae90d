"""arc6d benchmark harness: YCB-Video readers, initialization sources, runner, reports and the ``bench`` CLI."""

from __future__ import annotations


def version() -> str:
    """The installed arc6d version (``pyproject.toml``), or ``"unknown"`` in a checkout that is not installed."""
    try:
        from importlib.metadata import PackageNotFoundError
        from importlib.metadata import version as dist_version
    except ImportError:  # pragma: no cover
        return "unknown"
    try:
        return dist_version("arc6d")
    except PackageNotFoundError:
        return "unknown"
