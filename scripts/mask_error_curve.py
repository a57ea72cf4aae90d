"""Refinement gain under known mask errors of the observed abstraction (ORACLE features; a diagnostic).

The observed abstraction is the oracle (features rendered at the GT poses), then its segmentation is degraded
on purpose: ``erode:K`` removes a K-px band inside every object's mask (features there become background 0),
``bleed:K`` grows every mask K px into the background, the new ring taking its object's mean feature. Every
preset refines the same initial poses; the table gives refined − init ADD / ADD-S AUC (MEAN and ALL).

    python3 scripts/mask_error_curve.py --data-root DIR --init posecnn --limit 12 \\
        --errors none,erode:3,bleed:3,bleed:8 --presets paper,ray-pyramid,robust --out OUT

Writes ``OUT/mask_error_curve.csv`` / ``.md`` (one row per preset and mask error) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("LP_NUM_THREADS", "1")  # one llvmpipe thread (set before the GL context)


def degrade(A: np.ndarray, inst: np.ndarray, error: str) -> tuple[np.ndarray, np.ndarray]:
    """A (H, W, D) oracle features, inst (H, W) instance ids -> degraded (A, inst) for ``error``:
    ``none``, ``erode:K`` or ``bleed:K`` (K pixels)."""
    import cv2
    from scipy import ndimage

    A, inst = A.copy(), inst.copy()
    if error == "none":
        return A, inst
    kind, _, k = error.partition(":")
    k = int(k)
    if kind == "erode":
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
        keep = np.zeros_like(inst, dtype=bool)
        for i in np.unique(inst[inst > 0]):
            keep |= cv2.erode((inst == i).astype(np.uint8), kernel).astype(bool)
        A[~keep] = 0.0
        inst[~keep] = 0
        return A, inst
    if kind == "bleed":
        dist, (iy, ix) = ndimage.distance_transform_edt(inst == 0, return_indices=True)
        ring = (inst == 0) & (dist <= k)
        nearest = inst[iy, ix]
        means = {i: A[inst == i].mean(axis=0) for i in np.unique(inst[inst > 0])}
        for i, m in means.items():
            sel = ring & (nearest == i)
            A[sel] = m
            inst[sel] = i
        return A, inst
    raise ValueError(f"unknown mask error {error!r} (none, erode:K, bleed:K)")


def parse_presets(text: str) -> dict[str, dict]:
    """``paper,ray-pyramid,robust`` or ``name={json overrides}`` items separated by ``;``."""
    from refiner.refine import REFINE_PRESETS

    out = {}
    for item in text.split(";") if "=" in text else text.split(","):
        name, _, js = item.partition("=")
        if js:
            base = json.loads(js)
            preset = base.pop("preset", "paper")
            out[name] = {**REFINE_PRESETS[preset], **base}
        else:
            out[name] = dict(REFINE_PRESETS[name])
    return out


def main(argv=None) -> int:
    from refiner.presets import DEFAULT_ITERATIONS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--init", default="posecnn")
    ap.add_argument("--limit", type=int, default=12)
    ap.add_argument("--errors", default="none,erode:3,bleed:3,bleed:8")
    ap.add_argument("--presets", default="paper,ray-pyramid,robust")
    ap.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)

    import pandas as pd
    import torch

    torch.set_num_threads(1)

    import metrics
    from bench.datasets import YCBVideo
    from bench.inits import load_init
    from refiner.gbuffer import GBufferRenderer
    from refiner.mesh import load_mesh
    from refiner.oracle import oracle_features
    from refiner.refine import RefineConfig, refine_scene

    ds = YCBVideo(args.data_root, None)
    init = load_init(args.init, ds)
    presets = parse_presets(args.presets)
    errors = args.errors.split(",")
    meshes, renderers, trees = {}, {}, {}
    rows = []
    t0 = time.time()
    for fi in range(min(args.limit, len(ds))):
        frame = ds.frame(fi)
        est = init.estimates(frame)
        for o in frame.objects:
            if o.class_id not in meshes:
                m = load_mesh(ds.mesh_path(o.class_id))
                meshes[o.class_id] = m.with_features(oracle_features(m))
        w, h = frame.color_size() if frame.has_images() else (640, 480)
        if (w, h) not in renderers:
            renderers[(w, h)] = GBufferRenderer(w, h)
        rend = renderers[(w, h)]
        gt = rend.render(
            [meshes[o.class_id] for o in frame.objects], np.stack([o.T_cam_obj for o in frame.objects]), frame.K
        )
        present = [j for j, o in enumerate(frame.objects) if est.get(o.class_id) is not None]
        remap = np.zeros(len(frame.objects) + 1, dtype=np.int32)
        for k, j in enumerate(present):
            remap[j + 1] = k + 1
        T0 = np.stack([est[frame.objects[j].class_id] for j in present]) if present else None
        for err in errors:
            A, inst = degrade(gt.feat, gt.inst, err)
            A_obs = torch.as_tensor(A).permute(2, 0, 1).contiguous()
            for pname, pcfg in presets.items():
                T = T0
                if present:
                    cfg = RefineConfig(**{**pcfg, "iterations": args.iterations})
                    T = refine_scene(
                        rend,
                        [meshes[frame.objects[j].class_id] for j in present],
                        T0,
                        frame.K,
                        A_obs,
                        cfg,
                        obs_mask=torch.as_tensor(inst > 0),
                        obs_inst=remap[inst],
                    ).poses
                for j, o in enumerate(frame.objects):
                    pts = ds.model_points(o.class_id)
                    if o.class_id not in trees:
                        trees[o.class_id] = metrics.model_tree(pts)
                    Rg, tg = o.T_cam_obj[:3, :3], o.T_cam_obj[:3, 3]
                    row = {"frame": frame.key, "class_id": o.class_id, "error": err, "preset": pname}
                    for tag, P in (("init", T0), ("refined", T)):
                        if j in present:
                            Tj = P[present.index(j)]
                            row[f"add_{tag}"] = float(metrics.add(pts, Tj[:3, :3], Tj[:3, 3], Rg, tg))
                            row[f"adds_{tag}"] = float(
                                metrics.adds(pts, Tj[:3, :3], Tj[:3, 3], Rg, tg, tree=trees[o.class_id])
                            )
                        else:
                            row[f"add_{tag}"] = row[f"adds_{tag}"] = float("inf")
                    rows.append(row)
        print(f"frame {fi + 1}/{min(args.limit, len(ds))} done ({time.time() - t0:.0f} s)", file=sys.stderr, flush=True)
    inst_df = pd.DataFrame(rows)
    names = ds.class_names
    table = []
    for (pname, err), g in inst_df.groupby(["preset", "error"], sort=False):
        res = {"preset": pname, "mask_error": err, "n": len(g)}
        for tag in ("init", "refined"):
            t = metrics.auc_table(g.rename(columns={f"add_{tag}": "add", f"adds_{tag}": "adds"}), names)
            t = t.set_index("object")
            for row in ("MEAN", "ALL"):
                res[f"{tag} ADD {row}"] = float(t.loc[row, "ADD"])
                res[f"{tag} ADD-S {row}"] = float(t.loc[row, "ADD-S"])
        for row in ("MEAN", "ALL"):
            res[f"gain ADD {row}"] = res[f"refined ADD {row}"] - res[f"init ADD {row}"]
            res[f"gain ADD-S {row}"] = res[f"refined ADD-S {row}"] - res[f"init ADD-S {row}"]
        table.append(res)
    df = pd.DataFrame(table)
    cols = ["preset", "mask_error", "gain ADD MEAN", "gain ADD-S MEAN", "gain ADD ALL", "gain ADD-S ALL"]
    print(df[cols].to_string(index=False, float_format=lambda v: f"{v:+.1f}"))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        df.to_csv(args.out / "mask_error_curve.csv", index=False)
        (args.out / "mask_error_curve.md").write_text(
            "ORACLE features with injected mask errors (diagnostic). Refined − init AUC, percent points.\n\n"
            + df[cols].to_markdown(index=False, floatfmt="+.1f")
            + "\n"
        )
        inst_df.to_parquet(args.out / "instances.parquet", index=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
