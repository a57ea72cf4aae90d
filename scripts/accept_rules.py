"""Replay acceptance rules on finished `bench run` directories (offline: no rendering).

Every run with the acceptance check on records, per object, the optimiser's pose (``T_optimised``), the pose
kept (``T_refined``) and the depth, mask and edge scores of both the init and the optimised pose. This script scores
the init, the optimiser's poses (no check) and the poses a candidate rule keeps, as AUC MEAN / ALL:

    python scripts/accept_rules.py RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd


def _auc(df, add, adds, class_names):
    import metrics

    t = metrics.auc_table(
        pd.DataFrame({"class_id": df["class_id"].astype(int), "add": add, "adds": adds}), class_names
    ).set_index("object")
    return {f"{c} {r}": float(t.loc[r, c]) for c in ("ADD", "ADD-S") for r in ("MEAN", "ALL")}


def rules(df) -> dict[str, np.ndarray]:
    """name -> (n,) bool keep-the-optimised mask."""
    d0, d1 = df["depth_score_init"].to_numpy(), df["depth_score_refined"].to_numpy()
    m0, m1 = df["mask_score_init"].to_numpy(), df["mask_score_refined"].to_numpy()
    hasd, hasm = np.isfinite(d0) & np.isfinite(d1), np.isfinite(m0) & np.isfinite(m1)
    out = {"none (no check)": np.ones(len(df), bool)}
    out["depth<=, else mask<="] = np.where(hasd, d1 <= d0, np.where(hasm, m1 <= m0, True))
    for eps in (0.01, 0.02):
        out[f"depth<=init-{eps}, else mask"] = np.where(hasd, d1 <= d0 - eps, np.where(hasm, m1 <= m0, True))
    out["mask<= only"] = np.where(hasm, m1 <= m0, True)
    out["depth<= and mask<="] = np.where(hasd, d1 <= d0, True) & np.where(hasm, m1 <= m0, True)
    out["depth+mask sum<="] = np.where(
        hasd & hasm, d1 + m1 <= d0 + m0, np.where(hasd, d1 <= d0, np.where(hasm, m1 <= m0, True))
    )
    if "edge_score_init" in df:
        e0, e1 = df["edge_score_init"].to_numpy(), df["edge_score_refined"].to_numpy()
        hase = np.isfinite(e0) & np.isfinite(e1)
        dm0, dm1 = np.where(hasd, d0, m0), np.where(hasd, d1, m1)
        hasdm = hasd | hasm
        out["edge<= only"] = np.where(hase, e1 <= e0, True)
        out["(depth else mask)<= and edge<="] = np.where(hasdm, dm1 <= dm0, True) & np.where(hase, e1 <= e0, True)
        lost = np.isfinite(d0) | np.isfinite(m0) | np.isfinite(e0)  # the init has evidence, the refined none
        out["(depth else mask)+edge sum<=, lost (shipped)"] = np.where(
            hasdm & hase, dm1 + e1 <= dm0 + e0, np.where(hasdm, dm1 <= dm0, np.where(hase, e1 <= e0, ~lost))
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--json", default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    from bench.datasets import YCBVideo
    from bench.scoring import score_instances

    report = {}
    for run in args.runs:
        run = Path(run)
        cfg = json.loads((run / "config.json").read_text())["config"]
        ds = YCBVideo(cfg["data_root"], cfg["keyframes"])
        df = pd.read_parquet(run / "instances.parquet")
        df = df[(df["class_id"] > 0) & (df["status"] == "ok")].reset_index(drop=True)
        cids = df["class_id"].astype(int).to_numpy()
        T_gt = np.stack([np.asarray(v, float).reshape(4, 4) for v in df["T_gt"]])
        T_opt = np.stack([np.asarray(v, float).reshape(4, 4) for v in df["T_optimised"]])
        e = score_instances(ds, cids, T_opt, T_gt)
        init = _auc(df, df["add_init"], df["adds_init"], ds.class_names)
        res = {"init": init, "check as run": _auc(df, df["add_refined"], df["adds_refined"], ds.class_names)}
        for name, keep in rules(df).items():
            add = np.where(keep, e["add"], df["add_init"])
            adds = np.where(keep, e["adds"], df["adds_init"])
            a = _auc(df, add, adds, ds.class_names)
            res[name] = {**{k: round(a[k] - init[k], 2) for k in a}, "kept": f"{int(keep.sum())}/{len(keep)}"}
        res["check as run"] = {k: round(res["check as run"][k] - init[k], 2) for k in init}
        report[run.name] = res
        print(f"== {run.name}  ({len(df)} objects; init " + ", ".join(f"{k} {v:.1f}" for k, v in init.items()) + ")")
        print(f"   {'rule':40s} {'ADD M':>7s} {'ADD A':>7s} {'ADDS M':>7s} {'ADDS A':>7s}  kept")
        for name, r in res.items():
            if name == "init":
                continue
            print(
                f"   {name:40s} {r['ADD MEAN']:7.2f} {r['ADD ALL']:7.2f} {r['ADD-S MEAN']:7.2f} "
                f"{r['ADD-S ALL']:7.2f}  {r.get('kept', '')}"
            )
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
