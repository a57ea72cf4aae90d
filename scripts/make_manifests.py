"""Regenerate ``data_manifests/`` from ``../shared`` (run from anywhere: ``python scripts/make_manifests.py``).

Writes ``ycbv_test_keyframes.txt``, ``classes.txt``, ``ycbv_test.json`` and ``checksums.sha256``; see
``data_manifests/__init__.py`` for what each holds. ``--check`` compares instead of writing (exit 1 on a difference).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections import Counter
from pathlib import Path

from bench.paths import shared_dir
from data_manifests import MANIFEST_DIR, file_sha256, tree_sha256

POSECNN_SYMMETRIC = [13, 16, 19, 20, 21]
BOP_SYMMETRIC = [1, 13, 14, 16, 18, 19, 20, 21]
# Intrinsics of the two YCB-Video cameras (SOURCES.md; meta.mat samples, BOP scene_camera.json, DenseFusion loaders).
CAMERAS = [
    {
        "videos": [0, 59],
        "fx": 1066.778,
        "fy": 1067.487,
        "cx": 312.9869,
        "cy": 241.3109,
        "note": "videos 0000-0059 and data_syn",
    },
    {
        "videos": [60, 91],
        "fx": 1077.836,
        "fy": 1078.189,
        "cx": 323.7872,
        "cy": 279.6921,
        "note": "videos 0060-0091 (second camera)",
    },
]
POSECNN_ICP_RESULTS = "ycbv_public/akeaveny_densefusion/tools/YCB/matlab/results/posecnn"
DF_ITERATIVE_RESULTS = "ycbv_public/akeaveny_densefusion/tools/YCB/matlab/results/df_iterative"


def build(shared: Path) -> dict[str, str]:
    """File name -> text content of every manifest file."""
    ycbv = shared / "ycbv"
    keyframe_txt = (ycbv / "image_sets" / "keyframe.txt").read_text(encoding="utf-8")
    classes_txt = (ycbv / "image_sets" / "classes.txt").read_text(encoding="utf-8")
    keys = [k for k in keyframe_txt.split() if k]
    classes = [c for c in classes_txt.split() if c]
    scenes = Counter(k.split("/")[0] for k in keys)
    trees = {}
    for rel, pattern in [
        ("ycbv/data", "*/*-meta.mat"),
        (POSECNN_ICP_RESULTS, "*.mat"),
        (DF_ITERATIVE_RESULTS, "*.mat"),
    ]:
        digest, count = tree_sha256(shared / rel, pattern)
        trees[rel] = {"pattern": pattern, "files": count, "sha256": digest}
    manifest = {
        "name": "ycbv_test",
        "description": "YCB-Video test keyframes (YCB_Video_toolbox keyframe.txt order) and dataset constants",
        "keyframes_file": "ycbv_test_keyframes.txt",
        "keyframes_sha256": hashlib.sha256(keyframe_txt.encode()).hexdigest(),
        "num_keyframes": len(keys),
        "scene_counts": dict(sorted(scenes.items())),
        "classes_file": "classes.txt",
        "classes_sha256": hashlib.sha256(classes_txt.encode()).hexdigest(),
        "classes": classes,
        "symmetric": {
            "posecnn": POSECNN_SYMMETRIC,
            "bop": BOP_SYMMETRIC,
            "note": "1-based class ids; posecnn = PoseCNN/DeepIM/CosyPose ADD(-S) set, bop = bop_toolkit 'ad' set",
        },
        "cameras": CAMERAS,
        "factor_depth": 10000,
        "image_size": {"width": 640, "height": 480},
        "shared_trees": trees,
    }
    small = ["ycbv/image_sets/keyframe.txt", "ycbv/image_sets/classes.txt"]
    small += [f"ycbv/models/{c}/points.xyz" for c in classes]
    checksums = "".join(f"{file_sha256(shared / rel)}  {rel}\n" for rel in small)
    return {
        "ycbv_test_keyframes.txt": keyframe_txt,
        "classes.txt": classes_txt,
        "ycbv_test.json": json.dumps(manifest, indent=1) + "\n",
        "checksums.sha256": checksums,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--shared", type=Path, default=shared_dir(), help="the shared data folder (bench.paths.shared_dir)"
    )
    parser.add_argument("--check", action="store_true", help="compare with data_manifests/ instead of writing")
    args = parser.parse_args(argv)
    files = build(args.shared)
    differ = []
    for name, text in files.items():
        path = MANIFEST_DIR / name
        if args.check:
            if not path.is_file() or path.read_text(encoding="utf-8") != text:
                differ.append(name)
        else:
            path.write_text(text, encoding="utf-8")
            print(f"wrote {path}")
    if differ:
        print("differ from ../shared: " + ", ".join(differ))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
