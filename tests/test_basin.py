"""bench basin: a runner run with a perturbed init, tabulated per bin (rot: angle, trans: pixel overlap)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from bench.basin import basin, init_spec, tabulate
from bench.errors import InputError
from bench.paths import ycbv_dir
from bench.runner import RunConfig

torch.set_num_threads(1)
YCBV = ycbv_dir()
pytestmark = pytest.mark.shared  # the real YCB-Video material (skipped where it is absent)


def sweep(axis, tmp_path, n=3):
    keys = tmp_path / "keys.txt"
    keys.write_text("\n".join((YCBV / "image_sets" / "keyframe.txt").read_text().split()[:n]) + "\n")
    cfg = {"data_root": str(YCBV), "keyframes": str(keys), "abstraction": "none", "iterations": 0, "seed": 4}
    return basin(axis, tmp_path / "out", RunConfig(init="gt", **cfg), workers=1, progress=False, quiet=True)


def test_init_specs():
    assert init_spec("rot", 3) == "perturbed:45,0,3" and init_spec("trans", 0) == "perturbed:0,0.05,0"
    with pytest.raises(InputError, match="--axis"):
        init_spec("scale", 0)


def test_rot_sweep_outputs(tmp_path):
    res = sweep("rot", tmp_path)
    csv = pd.read_csv(tmp_path / "out" / "basin_rot.csv")
    assert list(csv.columns) == ["bin", "count", "init ADD", "init ADD-S", "ADD", "ADD-S"]
    # abstraction none: refined = init, so the init columns equal the refined ones
    assert np.allclose(csv["init ADD"], csv["ADD"], equal_nan=True) and np.allclose(
        csv["init ADD-S"], csv["ADD-S"], equal_nan=True
    )
    assert csv["bin"].tolist()[:2] == ["(0-5]", "(5-10]"] and len(csv) == 9
    inst = res.instances
    assert csv["count"].sum() == len(inst) == 15
    assert inst["rot_init_deg"].between(0, 45).all() and (inst["trans_init_m"] < 1e-12).all()
    # abstraction none: refined = init, so each bin's AUC is that of the initial errors in it
    assert np.array_equal(inst["add_refined"], inst["add_init"])
    from metrics import vocap_auc

    # the objects are dealt evenly over the 9 bins (15 objects: 1 or 2 per bin), each below --min-count 10,
    # so no AUC is shown anywhere: empty CSV cells beside the count, "n < 10" in the Markdown
    assert csv["count"].max() - csv["count"].min() <= 1
    assert csv[["init ADD", "init ADD-S", "ADD", "ADD-S"]].isna().all().all()
    md = (tmp_path / "out" / "basin_rot.md").read_text()
    assert "init ADD" in md and md.count("n < 10") >= 4 * 9 and "fewer than 10 instances show no AUC" in md
    tex = (tmp_path / "out" / "basin_rot.tex").read_text()  # "<" in LaTeX text mode prints as an inverted "!"
    assert tex.count("n $<$ 10") == 4 * 9 and "n < 10" not in tex and tex.startswith("% requires")
    table = tabulate(inst, "rot", min_count=1)
    sel = inst["rot_init_deg"] <= 5
    assert table.iloc[0]["ADD"] == pytest.approx(100 * vocap_auc(inst.loc[sel, "add_refined"]))
    for suffix in ("png", "pdf", "parquet", "md", "tex"):
        assert (tmp_path / "out" / f"basin_rot.{suffix}").stat().st_size > 0


def test_trans_sweep_bins_by_overlap(tmp_path):
    res = sweep("trans", tmp_path, n=2)
    inst = res.instances
    assert inst["overlap_init_pct"].between(0, 100).all()
    # translation only, by at most 5 cm along a random direction (not per axis: that reaches 8.7 cm), the
    # lengths dealt over the 7 strata of [0, 5 cm] (one per bin), at most one object apart
    assert (inst["rot_init_deg"] < 1e-3).all() and (inst["trans_init_m"] <= 0.05 + 1e-9).all()
    strata = np.histogram(inst["trans_init_m"], bins=np.linspace(0, 0.05, 8))[0]
    assert strata.sum() == len(inst) and strata.max() - strata.min() <= 1
    table = tabulate(inst, "trans")
    assert table["bin"].iloc[-1] == "(90-100]" and table["count"].sum() == len(inst)
    assert table["bin"].iloc[0] == "(0-40]" and len(table) == 7  # below 40 % IoU one bin (rarely reached)


def test_samples_per_object_are_stratified_over_the_bins(tmp_path):
    """K = 9 stratified samples put every object in every 5° rotation bin exactly once."""
    keys = tmp_path / "keys.txt"
    keys.write_text("\n".join((YCBV / "image_sets" / "keyframe.txt").read_text().split()[:2]) + "\n")
    cfg = {"data_root": str(YCBV), "keyframes": str(keys), "abstraction": "none", "iterations": 0, "seed": 1}
    res = basin(
        "rot",
        tmp_path / "out",
        RunConfig(init="gt", **cfg),
        samples_per_object=9,
        workers=1,
        progress=False,
        quiet=True,
    )
    n_objects = len(res.instances) // 9
    assert n_objects > 0 and res.table["count"].tolist() == [n_objects] * 9
    assert sorted(res.instances["sample"].unique()) == list(range(9))
    assert "9 samples per object" in res.caption and (tmp_path / "out" / "run_rot_s8").is_dir()
    with pytest.raises(InputError, match="--samples-per-object"):
        basin("rot", tmp_path / "x", RunConfig(init="gt", **cfg), samples_per_object=0, workers=1, quiet=True)


def test_a_one_object_bin_never_shows_100():
    """One instance with a 7 cm error scored 100 by the toolbox's step sum; below --min-count: no AUC at all."""
    inst = pd.DataFrame(
        {
            "class_id": [21] + [1] * 10,
            "rot_init_deg": [2.0] + [12.0] * 10,
            "add_init": [0.073] + [0.01] * 10,
            "adds_init": [0.073] + [0.01] * 10,
            "add_refined": [0.070] + [0.01] * 10,
            "adds_refined": [0.070] + [0.01] * 10,
        }
    )
    table = tabulate(inst, "rot").set_index("bin")
    assert table.loc["(0-5]", "count"] == 1 and table.loc["(0-5]", ["init ADD", "ADD", "ADD-S"]].isna().all()
    assert table.loc["(10-15]", "count"] == 10 and table.loc["(10-15]", "ADD"] == pytest.approx(91.0)
    assert np.isfinite(tabulate(inst, "rot", min_count=1).set_index("bin").loc["(0-5]", "ADD"])


def test_stratified_perturbation_deals_objects_evenly_over_the_strata():
    from bench.datasets import YCBVideo
    from bench.inits import load_init
    from refiner.geometry import rotation_angle_rad

    ds = YCBVideo(YCBV)
    keys = ds.keys[:6]
    angles = []
    for sample in (0, 1):
        init = load_init(f"perturbed:45,0,3,strata=9,sample={sample}", ds)
        per = []
        for key in keys:
            frame = ds.frame(key)
            est = init.estimates(frame)
            per += [
                np.rad2deg(rotation_angle_rad(est[o.class_id][:3, :3], o.T_cam_obj[:3, :3]))
                for o in {o.class_id: o for o in frame.objects}.values()
            ]
        angles.append(np.asarray(per))
    counts = np.histogram(angles[0], bins=np.linspace(0, 45, 10))[0]
    assert counts.sum() == len(angles[0]) and counts.max() - counts.min() <= 1
    # the next sample moves every object to another stratum; a later frame read alone gets the same draw
    assert (np.floor(angles[0] / 5) != np.floor(angles[1] / 5)).all()
    fresh = load_init("perturbed:45,0,3,strata=9,sample=0", ds)
    last = ds.frame(keys[-1])
    np.testing.assert_array_equal(
        fresh.estimates(last)[last.objects[0].class_id],
        load_init("perturbed:45,0,3,strata=9,sample=0", ds).estimates(last)[last.objects[0].class_id],
    )


def test_small_bins_show_only_their_count(tmp_path):
    from bench.basin import plot_basin

    table = pd.DataFrame(
        {
            "bin": ["(0-5]", "(5-10]"],
            "count": [40, 1],
            "init ADD": [50.0, 100.0],
            "init ADD-S": [60.0, 100.0],
            "ADD": [70.0, 100.0],
            "ADD-S": [80.0, 100.0],
        }
    )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    captured = {}
    real_savefig = plt.Figure.savefig

    def spy(fig, path, **kw):
        captured["fig"] = fig
        return real_savefig(fig, path, **kw)

    plt.Figure.savefig = spy
    try:
        plot_basin(table, "rot", "caption", tmp_path / "b")
    finally:
        plt.Figure.savefig = real_savefig
    fig = captured["fig"]
    ax = fig.axes[0]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["init ADD", "init ADD-S", "refined ADD", "refined ADD-S"]
    bars = [p for p in ax.patches if p.get_height() > 0]
    assert len(bars) == 4 and all(b.get_x() < 0.5 for b in bars)  # only the n = 40 bin has bars
    texts = [t.get_text() for t in ax.texts]
    assert "100.0" not in texts and any(t.startswith("n = 1\n(n < 10") for t in texts)
    assert any("fewer than 10 instances show no AUC" in t.get_text() for t in fig.texts)
    assert ax.get_legend().get_bbox_to_anchor().y0 >= ax.bbox.y1 - 1  # the legend sits above the bars


def test_translation_sweep_shifts_along_random_directions():
    """``perturbed:0,0.05,...,strata=7`` (the trans sweep's init): rotation untouched, shift length inside its
    stratum of [0, 5 cm], direction spread over the sphere (not per axis, not along one axis)."""
    from bench.datasets import YCBVideo
    from bench.inits import load_init

    ds = YCBVideo(YCBV)
    init = load_init(init_spec("trans", 0, strata=7, sample=0), ds)
    shifts = []
    for key in ds.keys[:4]:
        frame = ds.frame(key)
        est = init.estimates(frame)
        for o in {o.class_id: o for o in frame.objects}.values():
            np.testing.assert_allclose(est[o.class_id][:3, :3], o.T_cam_obj[:3, :3], atol=1e-12)
            shifts.append(est[o.class_id][:3, 3] - np.asarray(o.T_cam_obj)[:3, 3])
    shifts = np.asarray(shifts)
    lengths = np.linalg.norm(shifts, axis=1)
    assert len(shifts) >= 14 and lengths.max() <= 0.05 + 1e-12
    counts = np.histogram(lengths, bins=np.linspace(0, 0.05, 8))[0]
    assert counts.max() - counts.min() <= 1
    directions = shifts / lengths[:, None]
    assert (np.abs(directions) > 1e-3).sum(axis=1).min() >= 2  # not along a camera axis
    assert np.abs(directions.mean(axis=0)).max() < 0.6  # spread, not one direction
