"""bench basin: a runner run with a perturbed init, tabulated per bin (rot: angle, trans: pixel overlap)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from bench.basin import basin, init_spec, tabulate
from bench.errors import InputError

torch.set_num_threads(1)
YCBV = Path(__file__).resolve().parents[1].parent / "shared" / "ycbv"


def sweep(axis, tmp_path, n=3):
    keys = tmp_path / "keys.txt"
    keys.write_text("\n".join((YCBV / "image_sets" / "keyframe.txt").read_text().split()[:n]) + "\n")
    cfg = {"data_root": str(YCBV), "keyframes": str(keys), "abstraction": "none", "iterations": 0, "seed": 4}
    return basin(axis, tmp_path / "out", cfg, {"workers": 1, "progress": False, "quiet": True})


def test_init_specs():
    assert init_spec("rot", 3) == "perturbed:45,0,3" and init_spec("trans", 0) == "perturbed:0,0.05,0"
    with pytest.raises(InputError, match="--axis"):
        init_spec("scale", 0)


def test_rot_sweep_outputs(tmp_path):
    res = sweep("rot", tmp_path)
    csv = pd.read_csv(tmp_path / "out" / "basin_rot.csv")
    assert list(csv.columns) == ["bin", "count", "ADD", "ADD-S"]
    assert csv["bin"].tolist()[:2] == ["(0-5]", "(5-10]"] and len(csv) == 9
    inst = res.instances
    assert csv["count"].sum() == len(inst) == 15
    assert inst["rot_init_deg"].between(0, 45).all() and (inst["trans_init_m"] < 1e-12).all()
    # abstraction none: refined = init, so each bin's AUC is that of the initial errors in it
    assert np.array_equal(inst["add_refined"], inst["add_init"])
    from metrics import vocap_auc

    sel = inst["rot_init_deg"] <= 5
    row = csv.iloc[0]
    if row["count"]:
        assert row["ADD"] == pytest.approx(100 * vocap_auc(inst.loc[sel, "add_refined"]))
    for suffix in ("png", "pdf", "parquet", "md", "tex"):
        assert (tmp_path / "out" / f"basin_rot.{suffix}").stat().st_size > 0


def test_trans_sweep_bins_by_overlap(tmp_path):
    res = sweep("trans", tmp_path, n=2)
    inst = res.instances
    assert inst["overlap_init_pct"].between(0, 100).all()
    assert (inst["rot_init_deg"] < 1e-3).all() and (inst["trans_init_m"] <= np.sqrt(3) * 0.05).all()
    table = tabulate(inst, "trans")
    assert table["bin"].iloc[-1] == "(90-100]" and table["count"].sum() == len(inst)
