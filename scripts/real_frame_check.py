"""Real-image check: refine perturbed GT on the two public real YCB-Video frames with the shipped
(synthetic-trained) learned abstraction, and draw what happened.

The frames (``../shared/ycbv_public/6DoF-Pose-Visualization/data/00000{1,2}-*``) are not in the dataset layout,
so :func:`build_real_layout` links them into a temporary YCB-Video-layout root (``data/0000/00000N-*``,
``image_sets/{keyframe,classes}.txt``, ``models`` -> ``../shared/ycbv/models``; no ``arc6d_synth.json``, so
the reader treats it as real data). The refinement is the project's own ``bench.pipeline.Pipeline``; the
initialization is ``bench.inits`` ``perturbed:ROT_DEG,TRANS_M,SEED``.

Outputs in ``--out``: ``frame_00000N_overlay.png`` (observed image with GT / init / refined silhouette
outlines), ``frame_00000N_abstract.png`` (observed image, A_O from the network, A_R at init and refined,
network segmentation), ``errors.csv`` / ``errors.md`` (per object: ADD, ADD-S, rotation and translation error
init vs refined) and ``check.json`` (settings, timings).

    LP_NUM_THREADS=1 python scripts/real_frame_check.py --out results/real_frames --init perturbed:15,0.02,0
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.paths import shared_dir

REPO = Path(__file__).resolve().parents[1]
SHARED = shared_dir()
REAL_FRAMES_DIR = SHARED / "ycbv_public" / "6DoF-Pose-Visualization" / "data"
YCBV_ROOT = SHARED / "ycbv"
FRAME_NAMES = ("000001", "000002")
SCENE = "0000"  # the frames' sequence is unknown; any 4-digit scene works for the reader
SUFFIXES = ("color.png", "depth.png", "label.png", "meta.mat")
# outline colours, RGB
GT_RGB = (255, 255, 255)
INIT_RGB = (255, 40, 40)
REFINED_RGB = (40, 255, 40)


def build_real_layout(
    root: str | Path,
    frames_dir: str | Path = REAL_FRAMES_DIR,
    ycbv_root: str | Path = YCBV_ROOT,
    frame_names=FRAME_NAMES,
) -> Path:
    """Link the real frames into a YCB-Video-layout folder ``root`` (created; must not hold a layout yet).

    ``root/data/0000/<name>-{color,depth,label}.png, -meta.mat`` -> ``frames_dir/<name>-*``;
    ``root/image_sets/classes.txt`` -> ``ycbv_root/image_sets/classes.txt``; ``root/models`` -> ``ycbv_root/models``;
    ``root/image_sets/keyframe.txt`` lists ``0000/<name>`` in order. Returns ``root``.
    Raises :class:`bench.errors.InputError` naming a missing source file.
    """
    from bench.errors import InputError

    root, frames_dir, ycbv_root = Path(root), Path(frames_dir), Path(ycbv_root)
    classes, models = ycbv_root / "image_sets" / "classes.txt", ycbv_root / "models"
    for path, what in ((classes, "class list"), (models, "models folder")):
        if not path.exists():
            raise InputError(path, f"{what} not found")
    for name in frame_names:
        for suffix in SUFFIXES:
            src = frames_dir / f"{name}-{suffix}"
            if not src.is_file():
                raise InputError(src, "real frame file not found")
    (root / "image_sets").mkdir(parents=True, exist_ok=True)
    (root / "data" / SCENE).mkdir(parents=True, exist_ok=True)
    (root / "image_sets" / "classes.txt").symlink_to(classes.resolve())
    (root / "models").symlink_to(models.resolve(), target_is_directory=True)
    (root / "image_sets" / "keyframe.txt").write_text("".join(f"{SCENE}/{n}\n" for n in frame_names))
    for name in frame_names:
        for suffix in SUFFIXES:
            (root / "data" / SCENE / f"{name}-{suffix}").symlink_to((frames_dir / f"{name}-{suffix}").resolve())
    return root


def object_errors(points: np.ndarray, T_est: np.ndarray, T_gt: np.ndarray, symmetric: bool) -> dict:
    """ADD / ADD-S / ADD(-S) (metres), rotation error (degrees), translation error and signed depth error
    ``z_est - z_gt`` (metres; > 0 = too far from the camera) of one estimate."""
    import metrics

    R, t, Rg, tg = T_est[:3, :3], T_est[:3, 3], T_gt[:3, :3], T_gt[:3, 3]
    add = float(metrics.add(points, R, t, Rg, tg))
    adds = float(metrics.adds(points, R, t, Rg, tg))
    return {
        "add": add,
        "adds": adds,
        "add_s": adds if symmetric else add,
        "rot_deg": float(metrics.rotation_error_deg(R, Rg)),
        "trans": float(metrics.translation_error(t, tg)),
        "depth": float(t[2] - tg[2]),
    }


def outline(mask: np.ndarray, thickness: int = 2) -> np.ndarray:
    """(H, W) bool boundary pixels (``thickness`` px wide) of a (H, W) bool mask."""
    import cv2

    m = mask.astype(np.uint8)
    k = np.ones((2 * thickness + 1, 2 * thickness + 1), np.uint8)
    return (m > 0) & ~(cv2.erode(m, k, borderValue=0) > 0)


def overlay_outlines(rgb: np.ndarray, layers: list[tuple[list[np.ndarray], tuple[int, int, int]]]) -> np.ndarray:
    """(H, W, 3) uint8 image with the outlines of each layer's masks drawn in the layer's colour (later on top)."""
    out = rgb.copy()
    for masks, colour in layers:
        for mask in masks:
            out[outline(mask)] = colour
    return out


def _features_rgb(A: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(H, W, D) features -> (H, W, 3) uint8 (first 3 channels min-max scaled by lo/hi; zero vectors black)."""
    A = np.asarray(A, np.float64)[..., :3]
    fg = np.abs(A).sum(-1) > 0
    out = np.zeros(A.shape, np.float64)
    out[fg] = np.clip((A[fg] - lo) / np.maximum(hi - lo, 1e-9), 0, 1)
    return (out * 255).round().astype(np.uint8)


def _label_rgb(label: np.ndarray) -> np.ndarray:
    """(H, W) class ids -> (H, W, 3) uint8 with a fixed colour per class (0 black)."""
    palette = (np.random.default_rng(5).integers(60, 256, (256, 3))).astype(np.uint8)
    palette[0] = 0
    return palette[np.asarray(label, np.int64)]


def save_abstract_sheet(
    path: Path, rgb, A_obs, A_init, A_refined, seg_label, gt_label, title: str, abstraction: str = "learned"
) -> None:
    """One PNG: observed RGB, A_O, A_R at init, A_R refined, network segmentation (learned only), GT label."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fg = np.abs(A_obs).sum(-1) > 0
    ref = A_obs[fg][:, :3] if fg.any() else np.zeros((1, 3))
    lo, hi = np.percentile(ref, 1, axis=0), np.percentile(ref, 99, axis=0)
    a_obs_title, seg_title = {
        "learned": ("A_O (network, synthetic-trained)", "network segmentation (init's classes)"),
        "texture": ("A_O (texture: image colours in the masks)", "segmentation at the init poses"),
    }.get(abstraction, (f"A_O ({abstraction}: at GT)", "GT label (oracle)"))
    panels = [
        (rgb, "observed RGB"),
        (_features_rgb(A_obs, lo, hi), a_obs_title),
        (_features_rgb(A_init, lo, hi), "A_R at init"),
        (_features_rgb(A_refined, lo, hi), "A_R refined"),
        (_label_rgb(seg_label), seg_title),
        (_label_rgb(gt_label), "GT label"),
    ]
    # constrained layout keeps each row's titles clear of the images above them (tight_layout clipped row 2)
    fig, axes = plt.subplots(2, 3, figsize=(12, 7.0), layout="constrained")
    for ax, (img, name) in zip(axes.ravel(), panels):
        ax.imshow(img)
        ax.set_title(name, fontsize=9)
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def save_overlay(path: Path, image: np.ndarray, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 6.4))
    ax.imshow(image)
    ax.set_title(title, fontsize=9)
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def check_frames(
    root: Path,
    out: Path,
    init: str,
    iterations: int,
    abstraction: str = "learned",
    checkpoint: str | None = None,
    refine_preset: str = "paper",
    depth_weight: float | None = None,
    render_detail: str | None = None,
) -> list[dict]:
    """Refine ``init`` on every keyframe of ``root``; write the pictures into ``out``; return per-object rows."""
    import torch

    from bench.pipeline import build_pipeline
    from bench.runner.config import RunConfig
    from metrics import POSECNN_SYMMETRIC

    extra = (("checkpoint", str(checkpoint)),) if checkpoint else ()
    if depth_weight is not None:
        extra = tuple(sorted(extra + (("depth_weight", float(depth_weight)),)))
    config = RunConfig(
        init=init,
        data_root=str(root),
        abstraction=abstraction,
        iterations=iterations,
        extra=extra,
        refine_preset=refine_preset,
        render_detail=render_detail or RunConfig.render_detail,
    )
    pipe = build_pipeline(config)
    rows = []
    for i in range(len(pipe.dataset)):
        frame = pipe.dataset.frame(i)
        name = frame.key.split("/")[1]
        estimates = pipe.init.estimates(frame)
        t0 = time.process_time()
        results = pipe.refine_frame(frame, estimates)
        cpu_s = time.process_time() - t0
        gt = {o.class_id: o.T_cam_obj for o in frame.objects}
        ok = [r for r in results if r.status == "ok"]
        for r in results:
            row = {
                "frame": name,
                "class_id": r.class_id,
                "object": pipe.dataset.class_name(r.class_id),
                "status": r.status,
                "frame_cpu_s": round(cpu_s, 2),
            }
            if r.status == "ok":
                pts = pipe.dataset.model_points(r.class_id)
                sym = r.class_id in POSECNN_SYMMETRIC
                for stage, T in (("init", r.T_init), ("refined", r.T_refined)):
                    for k, v in object_errors(pts, T, gt[r.class_id], sym).items():
                        row[f"{k}_{stage}"] = v
            rows.append(row)
        if not ok:
            continue
        rgb = frame.color()
        sil = {
            stage: [pipe.silhouette(frame, r.class_id, getattr(r, f"T_{stage}")) for r in ok]
            for stage in ("init", "refined")
        }
        sil_gt = [pipe.silhouette(frame, r.class_id, gt[r.class_id]) for r in ok]
        img = overlay_outlines(rgb, [(sil_gt, GT_RGB), (sil["init"], INIT_RGB), (sil["refined"], REFINED_RGB)])
        save_overlay(
            out / f"frame_{name}_overlay.png",
            img,
            f"real frame {name}: white = GT, red = init ({init}), green = refined ({abstraction}, {iterations} it.)",
        )
        if abstraction == "none":  # depth only: no abstract images to show
            continue
        cids = [r.class_id for r in ok]
        with torch.no_grad():
            A_obs, seg = pipe.observation_at(frame, cids, np.stack([r.T_init for r in ok]))
        A_init = pipe.render_abstract(frame, cids, np.stack([r.T_init for r in ok]))
        A_ref = pipe.render_abstract(frame, cids, np.stack([r.T_refined for r in ok]))
        save_abstract_sheet(
            out / f"frame_{name}_abstract.png",
            rgb,
            A_obs.permute(1, 2, 0).numpy(),
            A_init,
            A_ref,
            seg,
            frame.label(),
            f"real frame {name}: abstraction {abstraction}",
            abstraction,
        )
    return rows


def write_tables(rows: list[dict], out: Path) -> None:
    """``errors.csv`` (all numbers) and ``errors.md`` (ADD(-S) mm, rotation deg, translation mm; init -> refined)."""
    import pandas as pd

    df = pd.DataFrame(rows)
    df.to_csv(out / "errors.csv", index=False, float_format="%.6g")
    lines = [
        "| frame | object | ADD init→ref [mm] | ADD-S init→ref [mm] | rot init→ref [°] | trans init→ref [mm] "
        "| depth (z_est − z_gt) init→ref [mm] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["status"] != "ok":
            lines.append(f"| {r['frame']} | {r['object']} | {r['status']} | | | | |")
            continue
        mm = lambda k: f"{1000 * r[k + '_init']:.1f} → {1000 * r[k + '_refined']:.1f}"  # noqa: E731
        lines.append(
            f"| {r['frame']} | {r['object']} | {mm('add')} | {mm('adds')} | "
            f"{r['rot_deg_init']:.1f} → {r['rot_deg_refined']:.1f} | {mm('trans')} | {mm('depth')} |"
        )
    (out / "errors.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def _git_commit() -> str:
    import subprocess

    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None) -> int:
    from bench.runner.config import REFINE_PRESETS, RENDER_DETAILS, RunConfig

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="output folder (PNGs, errors.csv/.md, check.json)")
    p.add_argument("--init", default="perturbed:15,0.02,0", help="initialization spec (bench.inits)")
    p.add_argument("--iterations", type=int, default=RunConfig.iterations)
    p.add_argument(
        "--abstraction",
        default="learned",
        choices=("learned", "oracle", "none"),
        help="none: no abstract images; with --depth-weight the depth-only baseline",
    )
    p.add_argument("--checkpoint", default=None, help="learned-abstraction checkpoint (default: the reference one)")
    p.add_argument("--refine-preset", choices=REFINE_PRESETS, default=RunConfig.refine_preset, help="refinement preset")
    p.add_argument(
        "--depth-weight",
        type=float,
        default=None,
        metavar="W",
        help="weight of the depth term (default: the preset's; rgbd uses depth)",
    )
    p.add_argument(
        "--render-detail",
        choices=RENDER_DETAILS,
        default=RunConfig.render_detail,
        help="lod (coarse-to-fine, decimated meshes; the default) or full (the paper's render)",
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    args = p.parse_args(argv)
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import torch

    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.time(), time.process_time()
    with tempfile.TemporaryDirectory(prefix="arc6d_real_") as tmp:
        root = build_real_layout(Path(tmp) / "ycbv_real")
        rows = check_frames(
            root,
            args.out,
            args.init,
            args.iterations,
            args.abstraction,
            args.checkpoint,
            args.refine_preset,
            args.depth_weight,
            args.render_detail,
        )
    write_tables(rows, args.out)
    info = {
        "init": args.init,
        "iterations": args.iterations,
        "abstraction": args.abstraction,
        "refine_preset": args.refine_preset,
        "render_detail": args.render_detail,
        "depth_weight": args.depth_weight,
        "checkpoint": args.checkpoint or "shipped (bench/networks/descriptor_net.pt)",
        "frames": [f"../shared/{REAL_FRAMES_DIR.relative_to(SHARED)}/{n}-*" for n in FRAME_NAMES],
        "git_commit": _git_commit(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "wall_s": round(time.time() - t0, 1),
        "cpu_s": round(time.process_time() - c0, 1),
    }
    (args.out / "check.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    print((args.out / "errors.md").read_text(encoding="utf-8"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
