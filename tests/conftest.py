"""Shared test fixtures. `../shared` sits beside the checkout (locally and in CI)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def pytest_configure(config):
    try:
        import torch

        torch.set_num_threads(int(os.environ.get("ARC6D_TEST_THREADS", "2")))
    except ImportError:  # metrics-only environments
        pass


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.fail(f"../shared not found beside the checkout (looked at {SHARED})")
    return SHARED


@pytest.fixture(scope="session")
def ycbv_root(shared_dir) -> Path:
    return shared_dir / "ycbv"


@pytest.fixture(scope="session")
def repo_dir() -> Path:
    return REPO
