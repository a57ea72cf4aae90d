"""``bench synth``: render the synthetic YCB-Video benchmark (real dataset layout, PoseCNN-like inits).

Python API: :func:`generate` (one dataset), :func:`ensure_default_dataset` (the embedded default ``synth-mini``,
generated on first use into the cache). CLI: ``bench synth --out DIR --scenes N --frames-per-scene M --seed S``.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import logging
from pathlib import Path

from bench.atomic import default_cache_dir, mark_used  # default_cache_dir: its home is the light bench.atomic
from bench.errors import InputError

from .dataset import GENERATOR_VERSION, default_models_root, generate
from .realistic import APPEARANCES

log = logging.getLogger(__name__)

__all__ = [
    "GENERATOR_VERSION",
    "DEFAULT_DATASET",
    "DEFAULT_DATASET_NAME",
    "DEFAULT_DATASET_PREFIX",
    "add_arguments",
    "main",
    "generate",
    "ensure_default_dataset",
    "generation_lock",
]

DEFAULT_DATASET = {"scenes": 3, "frames_per_scene": 8, "seed": 0, "split": "test", "width": 640, "height": 480}
"""The embedded default ``synth-mini``: 3 scenes x 8 frames at 640x480, seed 0, test split."""
DEFAULT_DATASET_PREFIX = "synth-mini-v"
DEFAULT_DATASET_NAME = f"{DEFAULT_DATASET_PREFIX}{GENERATOR_VERSION}"
"""Its folder in the cache (:func:`ensure_default_dataset`); older generator versions left theirs under the same
prefix (``bench cache`` removes them)."""


def generation_lock(root: Path) -> Path:
    """The lock file, beside the default dataset's folder ``root``, held while it is generated."""
    return root.parent / f".{root.name}.lock"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``bench synth``."""
    parser.add_argument("--out", required=True, type=Path, help="output dataset root (created)")
    parser.add_argument("--scenes", type=int, default=3, help="number of object arrangements (default 3)")
    parser.add_argument("--frames-per-scene", type=int, default=8, help="camera poses per scene (default 8)")
    parser.add_argument("--seed", type=int, default=0, help="random seed; same seed = byte-identical files")
    parser.add_argument(
        "--split",
        choices=["test", "train"],
        default="test",
        help="scene ids from 9048 (test, default) or 9001 (train); no real YCB-Video scene uses them",
    )
    parser.add_argument("--width", type=int, default=640, help="image width px (default 640)")
    parser.add_argument("--height", type=int, default=480, help="image height px (default 480)")
    parser.add_argument(
        "--models-root",
        type=Path,
        default=None,
        help="YCB-Video models folder (default $ARC6D_MODELS or <shared>/ycbv/models, bench.paths)",
    )
    parser.add_argument(
        "--appearance",
        choices=APPEARANCES,
        default="procedural",
        help="procedural (random prints on the objects without a texture map; the embedded "
        "synth-mini) or realistic (real textures, YCB-Video-like desks, boards and clutter, "
        "camera and depth-sensor models)",
    )
    parser.add_argument(
        "--textures-root",
        type=Path,
        default=None,
        help="YCB texture maps for --appearance realistic (default $ARC6D_TEXTURES or "
        "../shared/ycbv_public/elpis-lab_YCB_Dataset/ycb)",
    )
    parser.add_argument("--preview", action="store_true", help="also write DIR/preview.png (contact sheet)")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="clear a non-empty --out folder first (without it, a non-empty folder is refused)",
    )


def main(args: argparse.Namespace) -> int:
    """Run ``bench synth`` from parsed arguments; prints the dataset root."""
    out = generate(
        args.out,
        scenes=args.scenes,
        frames_per_scene=args.frames_per_scene,
        seed=args.seed,
        split=args.split,
        width=args.width,
        height=args.height,
        models_root=args.models_root,
        preview=args.preview,
        overwrite=args.overwrite,
        appearance=args.appearance,
        textures_root=args.textures_root,
    )
    log.info(f"synthetic dataset written to {out}")
    if args.preview:
        log.info(f"preview: {out / 'preview.png'}")
    return 0


def _is_current(root: Path) -> bool:
    try:
        info = json.loads((root / "arc6d_synth.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and info.get("generator_version") == GENERATOR_VERSION


def ensure_default_dataset(cache_dir: str | Path | None = None) -> Path:
    """Root of the default ``synth-mini`` dataset in ``cache_dir`` (default :func:`default_cache_dir`),
    generating it first when its manifest is missing or from another generator version.

    Models come from :func:`bench.paths.models_dir` (``$ARC6D_MODELS`` or ``<shared>/ycbv/models``); InputError if
    none are found.
    Concurrent callers are serialised by a lock file, so only one process renders.
    """
    cache = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    root = cache / DEFAULT_DATASET_NAME
    if _is_current(root):
        mark_used(root)  # bench cache removes the least recently used first
        return root
    models_root = default_models_root()
    if not models_root.is_dir():
        raise InputError(
            models_root,
            "no YCB-Video models found to render the default synthetic dataset "
            "(set ARC6D_MODELS to a models folder or pass --data-root)",
            "ARC6D_MODELS",
        )
    try:
        cache.mkdir(parents=True, exist_ok=True)
        lock = open(generation_lock(root), "w")
    except OSError as exc:
        raise InputError(
            cache,
            f"cannot write the cache folder to generate the default synthetic dataset "
            f"({exc.strerror or exc}); set ARC6D_CACHE to a writable folder or pass --data-root",
            "ARC6D_CACHE",
        ) from None
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not _is_current(root):
            # overwrite: a folder without a current manifest is an interrupted or older generation
            try:
                generate(root, models_root=models_root, progress=False, preview=True, overwrite=True, **DEFAULT_DATASET)
            except OSError as exc:  # a full disk: the next command generates it again (no manifest)
                raise InputError(
                    root,
                    f"cannot write the default synthetic dataset ({exc.strerror or exc}); free "
                    "space or set ARC6D_CACHE to another folder",
                    "ARC6D_CACHE",
                ) from None
    return root
