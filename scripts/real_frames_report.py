"""The real-frame report: refined - init AUC of finished `bench run` directories, with the acceptance check on
(the pose each object kept, ``T_refined``) and off (the optimiser's pose, ``T_optimised``: what
``--no-accept-check`` keeps; the check does not change the optimisation), objects closer / farther, and pictures.

    python scripts/real_frames_report.py --out results/real_frames/val0000 RUN_DIR [RUN_DIR ...]

Writes ``OUT/summary.json``, ``OUT/summary.md`` (one row per run and check setting), and per run named in
``--pictures``: ``OUT/<run>_frame_<F>_overlay.jpg`` (white = GT, red = init, green = refined and kept, yellow =
the optimiser's pose the check rejected; each object rendered alone) and, for the learned abstraction,
``OUT/<run>_frame_<F>_abstract.jpg`` (observed image, A_O, A_R at init and refined, segmentation, GT label).
scripts/real_frames.sh makes the runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

SCRIPTS = Path(__file__).resolve().parent
CHECKS = ("on", "off")


def _poses(col) -> np.ndarray:
    return np.stack([np.asarray(v, float).reshape(4, 4) for v in col])


def _auc(class_ids, add, adds, class_names) -> dict[str, float]:
    import metrics

    t = metrics.auc_table(
        pd.DataFrame({"class_id": np.asarray(class_ids, int), "add": add, "adds": adds}), class_names
    ).set_index("object")
    return {f"{c} {r}": float(t.loc[r, c]) for c in ("ADD", "ADD-S") for r in ("MEAN", "ALL")}


def summarize(df: pd.DataFrame, add_opt: np.ndarray, adds_opt: np.ndarray, class_names) -> dict:
    """Figures of one run's ok objects ``df`` (instances.parquet rows) given the optimiser's poses' ADD / ADD-S
    (metres): per check setting, refined - init AUC (percent points), objects closer / farther (ADD) and kept."""
    cids = df["class_id"].to_numpy()
    a0, s0 = df["add_init"].to_numpy(float), df["adds_init"].to_numpy(float)
    init = _auc(cids, a0, s0, class_names)
    out = {"objects": int(len(df)), "init": {k: round(v, 2) for k, v in init.items()}}
    accepted = df["accepted"].to_numpy(bool) if "accepted" in df else np.ones(len(df), bool)
    checked = df["accept_basis"].fillna("").to_numpy(str) != "" if "accept_basis" in df else np.zeros(len(df), bool)
    for check, (add, adds) in (
        ("on", (df["add_refined"].to_numpy(float), df["adds_refined"].to_numpy(float))),
        ("off", (add_opt, adds_opt)),
    ):
        a = _auc(cids, add, adds, class_names)
        row = {k: round(a[k] - init[k], 2) for k in a}
        row["closer"], row["farther"] = int((add < a0).sum()), int((add > a0).sum())
        row["median_add_mm"] = round(1000 * float(np.median(add)), 1)
        if check == "on":
            row["kept"] = int((accepted & checked).sum()) if checked.any() else None
            row["checked"] = int(checked.sum())
        out[check] = row
    out["median_add_init_mm"] = round(1000 * float(np.median(a0)), 1)
    return out


def load_run(run: Path):
    """(config.json, dataset, ok rows of instances.parquet, ADD and ADD-S of the optimiser's poses)."""
    from bench.datasets import YCBVideo
    from bench.scoring import score_instances

    cfg = json.loads((run / "config.json").read_text())
    ds = YCBVideo(cfg["config"]["data_root"], cfg["config"]["keyframes"])
    df = pd.read_parquet(run / "instances.parquet")
    df = df[(df["class_id"] > 0) & (df["status"] == "ok")].reset_index(drop=True)
    T_opt = _poses(df["T_optimised"] if "T_optimised" in df else df["T_refined"])
    e = score_instances(ds, df["class_id"].astype(int).to_numpy(), T_opt, _poses(df["T_gt"]))
    return cfg, ds, df, e["add"], e["adds"]


def pictures(run: Path, cfg: dict, df: pd.DataFrame, out: Path, frames: list[str]) -> list[str]:
    """The overlay (and abstract sheet) of each frame key in ``frames``; returns the file names written."""
    import torch

    sys.path.insert(0, str(SCRIPTS))
    from real_frame_check import GT_RGB, INIT_RGB, REFINED_RGB, overlay_outlines, save_abstract_sheet, save_overlay

    from bench.pipeline import build_pipeline
    from bench.runner.config import RunConfig

    c = dict(cfg["config"])
    c["extra"] = tuple(sorted(c.get("extra", {}).items()))
    pipe = build_pipeline(RunConfig(**c))
    written = []
    for key in frames:
        rows = df[df["key"] == key]
        if not len(rows):
            continue
        i = int(rows["index"].iloc[0])
        frame = pipe.dataset.frame(i)
        rgb = frame.color()

        def sil(col, sel=slice(None), frame=frame, rows=rows):
            return [
                pipe.silhouette(frame, int(r.class_id), np.asarray(getattr(r, col), float).reshape(4, 4))
                for r in rows[sel].itertuples()
            ]

        acc = rows["accepted"].to_numpy(bool) if "accepted" in rows else np.ones(len(rows), bool)
        layers = [
            (sil("T_gt"), GT_RGB),
            (sil("T_init"), INIT_RGB),
            (sil("T_optimised", ~acc), (255, 220, 0)),
            (sil("T_refined", acc), REFINED_RGB),
        ]
        name = key.replace("/", "_")
        path = out / f"{run.name}_frame_{name}_overlay.jpg"
        save_overlay(
            path,
            overlay_outlines(rgb, layers),
            f"{run.name}, real frame {key}: white = GT, red = init, green = refined (kept), "
            f"yellow = refined, rejected by the check",
        )
        written.append(path.name)
        if c["abstraction"] == "none":
            continue
        cids = rows["class_id"].astype(int).tolist()
        with torch.no_grad():
            A_obs, seg = pipe.observation_at(frame, cids, _poses(rows["T_init"]))
        A_init = pipe.render_abstract(frame, cids, _poses(rows["T_init"]))
        A_ref = pipe.render_abstract(frame, cids, _poses(rows["T_optimised"]))
        path = out / f"{run.name}_frame_{name}_abstract.jpg"
        save_abstract_sheet(
            path,
            rgb,
            A_obs.permute(1, 2, 0).numpy(),
            A_init,
            A_ref,
            seg,
            frame.label(),
            f"{run.name}, real frame {key}: abstraction {c['abstraction']}",
            c["abstraction"],
        )
        written.append(path.name)
    return written


def markdown(report: dict) -> str:
    lines = [
        "| run | check | ADD MEAN | ADD ALL | ADD-S MEAN | ADD-S ALL | closer / farther (ADD) | median ADD [mm] "
        "| kept |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in report.items():
        for check in CHECKS:
            f = r[check]
            kept = f"{f['kept']} / {f['checked']}" if check == "on" and f.get("kept") is not None else "all"
            lines.append(
                f"| {name} | {check} | {f['ADD MEAN']:+.1f} | {f['ADD ALL']:+.1f} | {f['ADD-S MEAN']:+.1f} "
                f"| {f['ADD-S ALL']:+.1f} | {f['closer']} / {f['farther']} | {r['median_add_init_mm']} → "
                f"{f['median_add_mm']} | {kept} |"
            )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--pictures", nargs="*", default=[], help="runs (folder names) to draw")
    ap.add_argument("--frames", nargs="*", default=["0000/000001"], help="frame keys to draw")
    ap.add_argument(
        "--same",
        nargs="*",
        default=[],
        metavar="RUN=OTHER:COLUMN",
        help="record the largest difference of RUN's T_refined from OTHER's COLUMN (T_refined or "
        "T_optimised) in summary.json (e.g. a --no-accept-check run against T_optimised)",
    )
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    report = {}
    for run in args.runs:
        if not (run / "instances.parquet").is_file():
            print(f"real_frames_report: {run / 'instances.parquet'}: not found", file=sys.stderr)
            return 2
        cfg, ds, df, add_opt, adds_opt = load_run(run)
        report[run.name] = summarize(df, add_opt, adds_opt, ds.class_names)
        report[run.name]["config"] = cfg["config"]
        if run.name in args.pictures:
            report[run.name]["pictures"] = pictures(run, cfg, df, args.out, args.frames)
    for spec in args.same:
        try:
            name, rest = spec.split("=")
            other, column = rest.split(":")
            a, b = (
                pd.read_parquet(args.runs[[r.name for r in args.runs].index(n)] / "instances.parquet")
                for n in (name, other)
            )
        except ValueError:
            print(f"real_frames_report: --same {spec!r}: RUN=OTHER:COLUMN with both runs given", file=sys.stderr)
            return 2
        a, b = (
            a.set_index(["key", "class_id"]),
            b.set_index(["key", "class_id"]).loc[a.set_index(["key", "class_id"]).index],
        )
        diff = float(np.abs(_poses(a["T_refined"]) - _poses(b[column])).max())
        report[name]["same_as"] = {"run": other, "column": column, "objects": int(len(a)), "max_abs_diff": diff}
        print(f"{name}: T_refined vs {other} {column}: max |difference| {diff:.3g} over {len(a)} objects")
    (args.out / "summary.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / "summary.md").write_text(markdown(report))
    print(markdown(report), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
