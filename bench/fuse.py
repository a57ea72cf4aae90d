"""``bench fuse``: fuse learned descriptors onto the object meshes (paper Sec. III-C, Fig. 3).

For each class: N random views (default 50) rendered with random light and background at the network's
training resolution, descriptors back-projected to the object frame, voxel-grid downsampled to ~5000 voxels,
4-NN inverse-distance interpolation per mesh vertex. Writes ``OUT/<class_name>.npz`` (``features`` (V, D),
``vertex_count``, ``checkpoint_sha256``, voxel info), ``OUT/fusion.json`` and ``OUT/fused_meshes.png``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from bench.errors import InputError
from refiner import training_defaults as hp

log = logging.getLogger(__name__)


@dataclass
class FuseConfig:
    """What ``bench fuse`` is given: one field per option, its default the CLI's."""

    checkpoint: Path
    data_root: Path | None = None  # None: the embedded synthetic benchmark
    out: Path | None = None  # None: CHECKPOINT_DIR/fused
    classes: str | None = None  # comma-separated class names or ids; None: all
    views: int = hp.FUSION_VIEWS
    frame_views: int = 0
    voxels: int = hp.FUSION_VOXELS
    seed: int = 0
    threads: int = 2
    device: str = "cpu"
    no_figure: bool = False

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "FuseConfig":
        """The config of parsed CLI arguments (other attributes of ``args`` are ignored)."""
        return cls(**{f.name: getattr(args, f.name) for f in fields(cls)})


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of :class:`FuseConfig`, with its defaults."""
    d = FuseConfig
    parser.add_argument("--checkpoint", required=True, type=Path, help="descriptor network checkpoint (.pt)")
    parser.add_argument(
        "--data-root",
        type=Path,
        default=d.data_root,
        help="YCB-Video-layout dataset whose models (and generated textures) are fused "
        "(default: the embedded synthetic benchmark)",
    )
    parser.add_argument("--out", type=Path, default=d.out, help="output folder (default CHECKPOINT_DIR/fused)")
    parser.add_argument("--classes", default=d.classes, help="comma-separated class names or ids (default all)")
    parser.add_argument("--views", type=int, default=d.views, help=f"rendered views per object (default {d.views})")
    parser.add_argument(
        "--frame-views",
        type=int,
        default=d.frame_views,
        metavar="N",
        help="also fuse the descriptors of the first N annotated frames of --data-root (their "
        f"images, depth and GT poses) with the rendered views (default {d.frame_views}: rendered "
        "views only, as in the paper)",
    )
    parser.add_argument("--voxels", type=int, default=d.voxels, help=f"target occupied voxels (default {d.voxels})")
    parser.add_argument("--seed", type=int, default=d.seed, help="seed of the view poses, light and backgrounds")
    parser.add_argument("--threads", type=int, default=d.threads, help=f"torch CPU threads (default {d.threads})")
    parser.add_argument("--device", default=d.device, choices=["cpu", "cuda"])
    parser.add_argument("--no-figure", action="store_true", help="skip OUT/fused_meshes.png")


def _class_ids(spec: str | None, class_names: list[str]) -> list[int]:
    if not spec:
        return list(range(1, len(class_names) + 1))
    ids = []
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        if item.isdigit() and 1 <= int(item) <= len(class_names):
            ids.append(int(item))
        elif item in class_names:
            ids.append(class_names.index(item) + 1)
        else:
            raise InputError(None, f"unknown class {item!r}", "--classes")
    return ids


def fused_figure(meshes: list, features: list[np.ndarray], path: Path, size_px: int = 160) -> Path:
    """Fig. 3-style picture: per object, its RGB render (top) and its fused descriptors as RGB (bottom).

    Descriptors are mapped to colours with one shared per-channel 1st-99th percentile range."""
    import cv2

    from refiner.abstraction.fusion import sample_view_poses
    from refiner.gbuffer import GBufferRenderer
    from refiner.render import LightSpec, render_rgb

    allf = np.concatenate(features)
    lo, hi = np.percentile(allf[:, :3], 1, axis=0), np.percentile(allf[:, :3], 99, axis=0)
    gb = GBufferRenderer(size_px, size_px)
    tiles = []
    for mesh, feat in zip(meshes, features):
        radius = float(np.linalg.norm(mesh.vertices, axis=1).max())
        dist = radius * 3.2
        T = sample_view_poses(np.random.default_rng(1), 1, (dist, dist))[0]
        f = 1.4 * size_px
        K = np.array([[f, 0, (size_px - 1) / 2], [0, f, (size_px - 1) / 2], [0, 0, 1]])
        rgb = render_rgb(
            [mesh],
            T[None],
            K,
            size_px,
            size_px,
            light=LightSpec(),
            background=np.full((size_px, size_px, 3), 255, np.uint8),
        ).color
        colours = np.clip((feat[:, :3] - lo) / np.maximum(hi - lo, 1e-6), 0, 1).astype(np.float32)
        g = gb.render([mesh.with_features(colours)], T[None], K)
        fimg = np.where(g.inst[..., None] > 0, (np.clip(g.feat, 0, 1) * 255).astype(np.uint8), 255).astype(np.uint8)
        tile = np.concatenate([rgb, fimg], axis=0)
        _put_fitting_text(tile, mesh.name, size_px - 6)
        tiles.append(tile)
    cols = min(7, len(tiles))
    while len(tiles) % cols:
        tiles.append(np.full_like(tiles[0], 255))
    rows = [np.concatenate(tiles[i : i + cols], axis=1) for i in range(0, len(tiles), cols)]
    sheet = np.concatenate(rows, axis=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return path


def _put_fitting_text(tile: np.ndarray, text: str, max_width_px: int, scale: float = 0.35) -> None:
    """Draw ``text`` at the tile's top left, the font shrunk until the whole text fits ``max_width_px``."""
    import cv2

    font = cv2.FONT_HERSHEY_SIMPLEX
    while scale > 0.2 and cv2.getTextSize(text, font, scale, 1)[0][0] > max_width_px:
        scale -= 0.01
    cv2.putText(tile, text, (3, 12), font, scale, (0, 0, 0), 1, cv2.LINE_AA)


def _frame_points(describe, dataset, num_frames: int, class_ids: set[int]) -> dict:
    """{class_id: ((P, 3), (P, D))} object-frame point-feature pairs from the first ``num_frames`` frames;
    ``describe(rgb (H, W, 3) uint8) -> (D, H, W)``."""
    from refiner.abstraction.fusion import frame_point_features

    per_class: dict[int, list] = {}
    for i in range(min(num_frames, len(dataset))):
        frame = dataset.frame(i)
        if not frame.has_images():
            raise InputError(
                frame.color_path, "--frame-views needs the frames' colour, depth and label images", "--frame-views"
            )
        desc = describe(frame.color())
        objects = [o for o in frame.objects if o.class_id in class_ids]
        for cid, pf in frame_point_features(desc, frame.depth_m(), frame.label(), frame.K, objects).items():
            per_class.setdefault(cid, []).append(pf)
    return {c: (np.concatenate([p for p, _ in v]), np.concatenate([f for _, f in v])) for c, v in per_class.items()}


def fuse(args: FuseConfig) -> dict:
    """The command as a function: ``args`` holds the CLI's options (:meth:`FuseConfig.from_args`).

    Returns:
        the fusion record written to ``OUT/fusion.json``.
    """
    if not Path(args.checkpoint).is_file():
        raise InputError(args.checkpoint, "checkpoint not found", "--checkpoint")
    if args.views < 0 or args.voxels < 10 or args.frame_views < 0 or args.views + args.frame_views < 1:
        raise InputError(None, "need --views >= 0, --frame-views >= 0 (not both 0) and --voxels >= 10", "--views")
    import torch

    from bench.datasets import YCBVideo, resolve_data_root
    from bench.paths import FUSED_DIR_NAME
    from data_manifests import file_sha256
    from refiner.abstraction import save_fused
    from refiner.abstraction.fusion import fuse_object
    from refiner.abstraction.pairs import dataset_meshes, random_background

    torch.set_num_threads(max(1, args.threads))
    dataset = YCBVideo(resolve_data_root(args.data_root))
    abstraction = _contrastive_abstraction(args)
    out = Path(args.out) if args.out else Path(args.checkpoint).parent / FUSED_DIR_NAME
    sha = file_sha256(args.checkpoint)
    K, width, height = _fusion_camera(dataset, abstraction.network_width_px or 320)
    mesh_for = dataset_meshes(dataset)

    def describe(rgb):
        return abstraction(rgb).cpu().numpy()

    class_ids = _class_ids(args.classes, dataset.class_names)
    extra = _frame_points(describe, dataset, args.frame_views, set(class_ids))
    record = _fusion_record(args, sha, dataset.root, width, height)
    meshes, feats = [], []
    t0 = time.time()
    for cid in class_ids:
        name = dataset.class_names[cid - 1]
        mesh = mesh_for(cid)
        rng = np.random.default_rng([args.seed, cid])
        fused, info = fuse_object(
            describe,
            mesh,
            K,
            width,
            height,
            rng,
            num_views=args.views,
            num_voxels=args.voxels,
            background=lambda r: random_background(r, width, height),
            extra=extra.get(cid),
        )
        save_fused(out, name, fused, sha, info)
        record["objects"][name] = {k: (float(v) if isinstance(v, float) else v) for k, v in info.items()}
        meshes.append(mesh)
        feats.append(fused)
        log.info(_fused_line(name, info, len(fused)))
    record["seconds"] = round(time.time() - t0, 1)
    if not args.no_figure:
        record["figure"] = str(fused_figure(meshes, feats, out / "fused_meshes.png"))
    (out / "fusion.json").write_text(json.dumps(record, indent=2) + "\n")
    log.info(f"wrote {len(meshes)} fused meshes to {out}")
    return record


def _fusion_record(args: FuseConfig, sha: str, data_root: Path, width: int, height: int) -> dict:
    """``fusion.json``'s fields known before any object is fused."""
    return {
        "checkpoint": str(args.checkpoint),
        "checkpoint_sha256": sha,
        "data_root": str(data_root),
        "views": args.views,
        "frame_views": args.frame_views,
        "voxels_target": args.voxels,
        "seed": args.seed,
        "resolution": [width, height],
        "objects": {},
    }


def _fused_line(name: str, info: dict, vertices: int) -> str:
    return (
        f"{name}: {info['views']} views + {info['extra_points']} frame points, {info['points']} points -> "
        f"{info['voxels']} voxels ({1000 * info['voxel_size_m']:.1f} mm), {vertices} vertices"
    )


def _contrastive_abstraction(args: FuseConfig):
    """The learned abstraction of ``--checkpoint`` (no background masking); InputError naming ``--checkpoint``
    when the file is not a network or its objective needs no fusion."""
    from bench.checkpoint import load_checkpoint_network
    from refiner.abstraction import LearnedAbstraction
    from refiner.abstraction.training import checkpoint_objective

    load_checkpoint_network(args.checkpoint, "cpu")  # a bad file is one clear line, before any work
    try:
        objective = checkpoint_objective(args.checkpoint)
        abstraction = LearnedAbstraction(args.checkpoint, device=args.device, mask_background=False)
    except ValueError as err:
        raise InputError(args.checkpoint, str(err), "--checkpoint") from None
    if objective != "contrastive":
        raise InputError(
            args.checkpoint,
            f"a {objective!r} checkpoint needs no fusion: its mesh features are the "
            "regression target itself (bench run uses them directly)",
            "--checkpoint",
        )
    return abstraction


def _fusion_camera(dataset, width: int) -> tuple[np.ndarray, int, int]:
    """``(K, width, height)`` of the rendered views: the dataset's first frame scaled to ``width`` pixels."""
    from refiner.geometry import scale_intrinsics

    frame = dataset.frame(0)
    K_full = np.asarray(frame.K, np.float64)
    if frame.has_images():
        full_h, full_w = frame.color().shape[:2]
    else:  # assume the principal point at the image centre
        full_w, full_h = 2 * (K_full[0, 2] + 0.5), 2 * (K_full[1, 2] + 0.5)
    scale = width / full_w
    return scale_intrinsics(K_full, scale, scale), width, int(round(full_h * scale))


def main(args: argparse.Namespace) -> int:
    fuse(FuseConfig.from_args(args))
    return 0
