"""Validation of abstraction checkpoints on a validation set (never on synth-mini or the reserved test seeds).

For each ``--checkpoint``: the dense figures of :class:`bench.coord_data.CoordinateValidation` (median
coordinate error in mm for coords checkpoints, foreground IoU, mask boundary error in px at the images'
resolution) and, unless ``--no-refine``, the refinement gain (refined - init, ADD / ADD-S AUC, MEAN and ALL rows)
of ``bench run --init INIT`` on the same frames for each ``--preset``. Writes ``OUT/validation.json`` and prints a
table. Example::

    LP_NUM_THREADS=1 python3 scripts/validate_descriptors.py --val-root /tmp/val11 --out out/val11 \
        --checkpoint results/descriptors/descriptor_net.pt --checkpoint results/descriptors_coords/descriptor_net.pt
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def table_rows(path: Path) -> dict[str, dict[str, float]]:
    with open(path, newline="") as fh:
        return {row["object"]: {k: float(v) for k, v in row.items() if k != "object"} for row in csv.DictReader(fh)}


def refinement_gain(run_dir: Path, frames: int | None = None) -> dict:
    """refined - init AUC (MEAN and ALL rows, ADD and ADD-S) of a finished run; with ``frames``, recomputed from
    its instances on the first ``frames`` frames only (to compare runs of different lengths on equal frames)."""
    if frames is None:
        init, refined = table_rows(run_dir / "init" / "table.csv"), table_rows(run_dir / "refined" / "table.csv")
    else:
        import pandas as pd

        from bench.runner.merge import load_instances, read_run_info
        from bench.scoring import auc_tables

        info = read_run_info(run_dir)
        merged = run_dir / "instances.parquet"  # else the finished shards of an unfinished run
        inst = pd.read_parquet(merged) if merged.is_file() else load_instances(run_dir, info, allow_partial=True)
        inst = inst[inst["index"] < frames]
        t_init, t_ref = auc_tables(inst, info["class_names"])

        def as_rows(t):
            return {r["object"]: {k: float(v) for k, v in r.items() if k != "object"} for r in t.to_dict("records")}

        init, refined = as_rows(t_init), as_rows(t_ref)
    out = {"frames": frames} if frames is not None else {}
    for row in ("MEAN", "ALL"):
        for metric in ("ADD", "ADD-S"):
            out[f"{row} {metric}"] = {
                "init": init[row][metric],
                "refined": refined[row][metric],
                "gain": round(refined[row][metric] - init[row][metric], 2),
            }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--val-root", required=True, type=Path)
    ap.add_argument("--checkpoint", action="append", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--init", default="posecnn")
    ap.add_argument("--preset", action="append", default=None, help="refinement presets (default paper, arc6d)")
    ap.add_argument("--limit", type=int, default=None, help="first N frames only (bench run --limit)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-refine", action="store_true")
    ap.add_argument(
        "--gain-frames",
        type=int,
        default=None,
        help="only print the gains of existing runs under --out on their first N frames (no new runs)",
    )
    args = ap.parse_args()
    presets = args.preset or ["paper", "ray-pyramid"]
    if args.gain_frames is not None:
        for ckpt in args.checkpoint:
            for preset in presets:
                run_dir = args.out / f"{ckpt.parent.name}-{preset}"
                gain = refinement_gain(run_dir, args.gain_frames)
                print(
                    f"{run_dir} ({args.gain_frames} frames): "
                    + ", ".join(
                        f"{k} {v['init']:.1f}->{v['refined']:.1f} ({v['gain']:+.1f})"
                        for k, v in gain.items()
                        if k != "frames"
                    )
                )
        return 0

    import torch

    torch.set_num_threads(1)
    from bench.coord_data import CoordinateValidation
    from refiner.abstraction.training import checkpoint_objective, load_network

    validation = CoordinateValidation(args.val_root, args.limit)
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    for ckpt in args.checkpoint:
        net = load_network(ckpt)
        objective = checkpoint_objective(ckpt)
        width = (net.checkpoint_extra.get("resolution") or [None])[0]
        entry = {
            "checkpoint": str(ckpt),
            "objective": objective,
            "dense": validation.evaluate(net, width, coords=objective == "coords"),
            "refinement": {},
        }
        for preset in [] if args.no_refine else presets:
            run_dir = args.out / f"{ckpt.parent.name}-{preset}"
            cmd = [
                sys.executable,
                "-m",
                "bench.cli",
                "run",
                "--init",
                args.init,
                "--data-root",
                str(args.val_root),
                "--checkpoint",
                str(ckpt),
                "--refine-preset",
                preset,
                "--out",
                str(run_dir),
                "--workers",
                str(args.workers),
            ]
            if args.limit:
                cmd += ["--limit", str(args.limit)]
            print("+", " ".join(cmd), file=sys.stderr)
            subprocess.run(cmd, check=True, cwd=REPO)
            entry["refinement"][preset] = {"command": " ".join(cmd[2:]), **refinement_gain(run_dir)}
        results.append(entry)
        (args.out / "validation.json").write_text(json.dumps(results, indent=2) + "\n")
    for e in results:
        d = e["dense"]
        err = "-" if d["coord_error_mm_median"] is None else f"{d['coord_error_mm_median']:.1f} mm"
        print(
            f"{e['checkpoint']} ({e['objective']}): coord error {err}, IoU {d['iou']:.3f}, "
            f"boundary {d['boundary_px']:.2f} px"
        )
        for preset, r in e["refinement"].items():
            print(
                "   "
                + preset
                + ": "
                + ", ".join(
                    f"{k} {v['init']:.1f}->{v['refined']:.1f} ({v['gain']:+.1f})"
                    for k, v in r.items()
                    if k != "command"
                )
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
