"""Shared test fixtures. The shared YCB-Video material is :func:`bench.paths.shared_dir` (``$ARC6D_SHARED``, else
``../shared`` beside the checkout); a test that needs it skips, with the reason, where it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from bench import paths
from bench.logs import show_on_std_streams

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
show_on_std_streams()  # tests that call the library directly see its output where the command line shows it

REPO = Path(__file__).resolve().parents[1]
SHARED = paths.shared_dir()


def pytest_configure(config):
    try:
        import torch

        torch.set_num_threads(int(os.environ.get("ARC6D_TEST_THREADS", "2")))
    except ImportError:  # metrics-only environments
        pass


CUDA_SKIP_REASON = (
    "needs a CUDA GPU: torch.cuda.is_available() is False on this machine (CPU-only torch build "
    "or no device), so the GPU path is not measured here; run these tests on a machine with CUDA"
)


def pytest_collection_modifyitems(config, items):
    """Tests marked ``shared`` skip where the shared YCB-Video material is absent, and tests marked ``cuda`` skip,
    with :data:`CUDA_SKIP_REASON`, where torch sees no CUDA device; each with the reason."""
    if not SHARED.is_dir():
        reason = f"needs the shared YCB-Video material: {SHARED} not found (set ${paths.SHARED_ENV})"
        for item in items:
            if item.get_closest_marker("shared"):
                item.add_marker(pytest.mark.skip(reason=reason))
    cuda_items = [item for item in items if item.get_closest_marker("cuda")]
    if not cuda_items:
        return
    try:
        import torch

        available = torch.cuda.is_available()
    except ImportError:
        available = False
    if not available:
        for item in cuda_items:
            item.add_marker(pytest.mark.skip(reason=CUDA_SKIP_REASON))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"needs the shared YCB-Video material: {SHARED} not found (set ${paths.SHARED_ENV})")
    return SHARED


@pytest.fixture(scope="session")
def ycbv_root(shared_dir) -> Path:
    return shared_dir / "ycbv"


@pytest.fixture(scope="session")
def ycbv_models() -> Path:
    """The YCB-Video models (:func:`bench.paths.models_dir`: ``$ARC6D_MODELS``, else the shared copy's); the test
    skips, with the reason, where they are absent."""
    models = paths.models_dir()
    if not models.is_dir():
        pytest.skip(f"needs the YCB-Video models: {models} not found (set ${paths.MODELS_ENV} or ${paths.SHARED_ENV})")
    return models


@pytest.fixture(scope="session")
def repo_dir() -> Path:
    return REPO
