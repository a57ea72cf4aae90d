"""Where arc6d finds its data, the YCB-Video models, its cache folder and the shipped networks.

The one home of these locations and of the environment variables that move them (read here and nowhere else):

- ``ARC6D_SHARED``: the public YCB-Video material (``ycbv/``: models, image sets, meta files; ``ycbv_public/``:
  published result files). Default: ``shared`` beside the checkout (``../shared`` from the repository root)
  when arc6d runs from a checkout, else ``../shared`` from the current folder.
- ``ARC6D_MODELS``: the YCB-Video models folder. Default: ``<shared>/ycbv/models``.
- ``ARC6D_TEXTURES``: the YCB texture maps of ``bench synth --appearance realistic``. Default:
  ``<shared>/ycbv_public/elpis-lab_YCB_Dataset/ycb``.
- ``ARC6D_CACHE``: the cache folder (synthetic datasets, GT / init / tree / mesh caches, file digests). Default:
  ``~/.cache/arc6d``.

The shipped networks are package data in :data:`NETWORKS_DIR` (``bench/networks/``), so an installed arc6d has
them wherever it runs from: the descriptor network, its descriptors fused onto the 21 meshes (``fused/``) and the
segmentation network beside it. A missing one is an error that says how to get one (:func:`shipped_network`).

Functions, not constants, for what the environment decides, so a test or a caller that sets a variable later
is heard.
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
CHECKOUT: Path | None = PACKAGE_DIR.parent if (PACKAGE_DIR.parent / "pyproject.toml").is_file() else None
"""The repository root when arc6d runs from a checkout (an editable install or the source tree), else None."""

NETWORKS_DIR = PACKAGE_DIR / "networks"
"""The shipped networks (package data): ``descriptor_net.pt``, ``segmentation_net.pt`` and ``fused/<class>.npz``."""
DESCRIPTOR_CHECKPOINT_NAME = "descriptor_net.pt"
SEGMENTATION_CHECKPOINT_NAME = "segmentation_net.pt"  # beside the descriptor checkpoint: the observed label map
FUSED_DIR_NAME = "fused"  # beside the descriptor checkpoint: the meshes' features
DESCRIPTOR_CHECKPOINT = NETWORKS_DIR / DESCRIPTOR_CHECKPOINT_NAME
SEGMENTATION_CHECKPOINT = NETWORKS_DIR / SEGMENTATION_CHECKPOINT_NAME

SHARED_ENV = "ARC6D_SHARED"
MODELS_ENV = "ARC6D_MODELS"
CACHE_ENV = "ARC6D_CACHE"
TEXTURES_ENV = "ARC6D_TEXTURES"

GET_A_NETWORK = (
    "reinstall arc6d (the networks ship with it), or train one with `bench train-descriptors` and "
    "`bench fuse` and pass --checkpoint; --abstraction oracle is a ground-truth diagnostic, not the "
    "method"
)
"""How to get a network, said by every error about a missing one."""


def _env_path(name: str) -> Path | None:
    value = os.environ.get(name, "").strip()  # the only read of the path variables
    return Path(value).expanduser() if value else None


def shared_dir() -> Path:
    """The public YCB-Video material: ``$ARC6D_SHARED``, else ``shared`` beside the checkout (or ``../shared``)."""
    env = _env_path(SHARED_ENV)
    if env is not None:
        return env
    return CHECKOUT.parent / "shared" if CHECKOUT is not None else Path("..", "shared").resolve()


def ycbv_dir() -> Path:
    """The YCB-Video dataset folder of the shared material (``<shared>/ycbv``)."""
    return shared_dir() / "ycbv"


def models_dir() -> Path:
    """The YCB-Video models: ``$ARC6D_MODELS``, else ``<shared>/ycbv/models``."""
    env = _env_path(MODELS_ENV)
    return env if env is not None else ycbv_dir() / "models"


def textures_dir() -> Path:
    """The YCB texture maps (``<name>/texture_map.png``): ``$ARC6D_TEXTURES``, else
    ``<shared>/ycbv_public/elpis-lab_YCB_Dataset/ycb``."""
    env = _env_path(TEXTURES_ENV)
    return env if env is not None else shared_dir() / "ycbv_public" / "elpis-lab_YCB_Dataset" / "ycb"


def cache_dir() -> Path:
    """The cache folder: ``$ARC6D_CACHE``, else ``~/.cache/arc6d``."""
    env = _env_path(CACHE_ENV)
    return env if env is not None else Path.home() / ".cache" / "arc6d"


def shipped_network(name: str = DESCRIPTOR_CHECKPOINT_NAME) -> Path:
    """A shipped network's file in :data:`NETWORKS_DIR`; :class:`bench.errors.InputError` (exit 2, one line saying
    how to get one) when it is missing."""
    path = NETWORKS_DIR / name
    if not path.is_file():
        from bench.errors import InputError

        raise InputError(path, "shipped network not found: " + GET_A_NETWORK, "--checkpoint")
    return path
