"""bench report: Table I (several runs side by side, Δ = refined - init), LaTeX/Markdown/CSV, BOP CSV, figure."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from bench.inits import read_bop_csv
from bench.inits.bop import bop_model_center
from bench.paths import ycbv_dir
from bench.report import report
from bench.runner import RunConfig, run

torch.set_num_threads(1)
YCBV = ycbv_dir()


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory, shared_dir):
    tmp = tmp_path_factory.mktemp("report")
    keys = tmp / "keys.txt"
    keys.write_text("\n".join((YCBV / "image_sets" / "keyframe.txt").read_text().split()[:2]) + "\n")
    dirs = []
    for init in ("perturbed:10,0.02,1", "gt"):
        cfg = RunConfig(init=init, data_root=str(YCBV), keyframes=str(keys), abstraction="none", iterations=0)
        dirs.append(run(cfg, tmp / init.replace(":", "_"), workers=1, progress=False, quiet=True))
    return tmp, dirs


def test_table_one_side_by_side(two_runs):
    tmp, (pert, gt) = two_runs
    paths = report([pert.run_dir, gt.run_dir], tmp / "rep", figure_frames=1)
    table = pd.read_csv(paths["csv"])
    assert table["object"].iloc[-2:].tolist() == ["ALL", "MEAN"]
    lab = "perturbed:10,0.02,1"  # labelled by what differs (the init), not "(1)" / "(2)"
    all_row = table.set_index("object").loc["ALL"]
    assert all_row[f"{lab} | init ADD"] == pytest.approx(pert.merged.init_table.set_index("object").loc["ALL", "ADD"])
    assert all_row[f"{lab} | delta ADD"] == pytest.approx(0.0)  # none: refined = init
    assert all_row["gt | init ADD-S"] > 99.0  # GT as init scores ~100
    tex = paths["tex"].read_text()
    assert r"\toprule" in tex and r"\midrule" in tex
    assert "+0.0" not in tex and "-0.0" not in tex and " & 0.0 & " in tex  # a zero delta: plain, uncoloured
    assert "NO refinement" in paths["md"].read_text()
    assert paths[f"figure:{lab}"].stat().st_size > 10_000


def test_bop_export_round_trips(two_runs):
    tmp, (pert, _) = two_runs
    paths = report([pert.run_dir], tmp / "rep1", figure_frames=0)
    bop = read_bop_csv(paths["bop:perturbed:10,0.02,1 [none]"], 21)
    inst = pert.merged.instances
    r = inst.iloc[3]
    scene, im = (int(v) for v in r["key"].split("/"))
    score, R, t_mm = bop[(scene, im)][int(r["class_id"])]
    T = np.asarray(r["T_refined"]).reshape(4, 4)
    pts = np.loadtxt(YCBV / "models" / r["object"] / "points.xyz")
    assert np.allclose(R, T[:3, :3]) and np.allclose(t_mm / 1000 - R @ bop_model_center(pts), T[:3, 3])
    path = paths["bop:perturbed:10,0.02,1 [none]"]
    assert path.name == "arc6d-perturbed-10-0.02-1-none_ycbv-test.csv"  # BOP's METHOD_DATASET-SPLIT.csv


def test_bop_export_round_trips_through_bench_eval(two_runs, capsys):
    """bench eval --init bop:<export> scores the refined poses exactly as the run did."""
    from bench.cli import main

    tmp, (pert, _) = two_runs
    paths = report([pert.run_dir], tmp / "rep2", figure_frames=0)
    keys = pert.merged.info["config"]["keyframes"]
    assert (
        main(
            [
                "eval",
                "--data-root",
                str(YCBV),
                "--keyframes",
                keys,
                "--init",
                f"bop:{paths['bop:perturbed:10,0.02,1 [none]']}",
                "--out",
                str(tmp / "ev"),
            ]
        )
        == 0
    )
    got = pd.read_csv(tmp / "ev" / "table.csv").set_index("object")
    want = pert.merged.refined_table.set_index("object")
    for row in ("ALL", "MEAN"):
        assert got.loc[row, "ADD"] == pytest.approx(want.loc[row, "ADD"], abs=5e-5)  # the CSV's 4 decimals
        assert got.loc[row, "ADD-S"] == pytest.approx(want.loc[row, "ADD-S"], abs=5e-5)


def test_table_one_keeps_adds_and_2cm_and_shows_a_shared_init_once(two_runs):
    from bench.report import load_run, table_one, table_one_latex, table_one_markdown

    tmp, (pert, gt) = two_runs
    same = [load_run(pert.run_dir), load_run(pert.run_dir)]  # two runs refining the same init
    same[1].label = "again"
    md = table_one_markdown(table_one(same)).splitlines()
    head = md[0]
    assert head.count("init ADD-S") == 1 and head.count("refined ADD(-S)") == 2 and head.count("refined <2cm") == 2
    assert "init <2cm" in head
    assert all(line.count("|") == head.count("|") for line in md[1:])
    tex = table_one_latex(table_one(same), "c").splitlines()
    spec = next(line for line in tex if line.startswith(r"\begin{tabular}"))
    n_cols = len(spec.removeprefix(r"\begin{tabular}{").removesuffix("}"))
    body = [line for line in tex if line.endswith(r"\\") and not line.startswith(" &")]
    assert all(line.count("&") == n_cols - 1 for line in body)
    md_diff = table_one_markdown(table_one([load_run(pert.run_dir), load_run(gt.run_dir)])).splitlines()[0]
    assert md_diff.count("init ADD-S") == 2  # different inits: one block each


def test_runs_differing_only_by_preset_are_labelled_by_preset(two_runs):
    """Two runs that differ only by --refine-preset: labelled 'preset paper' / 'preset arc6d', each run's BOP
    CSV and figure written under its own name (no overwrite), the BOP CSV named by the split."""
    from bench.report import run_labels

    tmp, _ = two_runs
    keys = tmp / "keys.txt"
    dirs = []
    for preset in ("paper", "arc6d"):
        cfg = RunConfig(
            init="perturbed:10,0.02,1",
            data_root=str(YCBV),
            keyframes=str(keys),
            abstraction="none",
            iterations=0,
            refine_preset=preset,
        )
        dirs.append(run(cfg, tmp / f"preset_{preset}", workers=1, progress=False, quiet=True).run_dir)
    paths = report(dirs, tmp / "rep_presets", figure_frames=1)
    md = paths["md"].read_text()
    assert "preset paper: refined ADD" in md and "preset arc6d: refined ADD" in md and "(1)" not in md
    bop = sorted(p.name for p in (tmp / "rep_presets" / "bop").glob("*.csv"))
    assert bop == ["arc6d-preset-arc6d_ycbv-test.csv", "arc6d-preset-paper_ycbv-test.csv"]
    figures = sorted(p.name for p in (tmp / "rep_presets").glob("qualitative_*.png"))
    assert figures == ["qualitative_preset-arc6d.png", "qualitative_preset-paper.png"]
    # runs equal in every field are told apart by their folders; one run given twice is refused
    infos = [
        {
            "config": {"init": "gt", "abstraction": "none", "iterations": 0, "data_root": "/d/x", "seed": 0},
            "plan": {"n_frames": 2},
        }
    ] * 2
    assert run_labels(infos, [Path("/a/run1"), Path("/b/run2")]) == ["run1", "run2"]

    # the rgbd preset's own depth weight is said by the preset; a --depth-weight that was set is named
    def info(preset, depth, extra):
        return {
            "config": {**infos[0]["config"], "refine_preset": preset, "extra": extra},
            "plan": {"n_frames": 2},
            "inputs": {"pipeline": {"depth_weight": depth}},
        }

    assert run_labels([info("rgb", 0.0, {}), info("rgbd", 0.1, {})]) == ["preset rgb", "preset rgbd"]
    assert run_labels([info("rgb", 0.1, {"depth_weight": 0.1}), info("rgbd", 0.1, {})]) == ["preset rgb", "preset rgbd"]
    assert run_labels([info("rgb", 0.5, {"depth_weight": 0.5}), info("rgbd", 0.1, {})]) == [
        "preset rgb, depth 0.5",
        "preset rgbd, depth 0.1",
    ]
    from bench.errors import InputError

    with pytest.raises(InputError, match="given twice"):
        report([dirs[0], dirs[0]], tmp / "rep_twice", figure_frames=0)


def test_bop_split_follows_the_frames():
    from bench.report import bop_split

    assert bop_split({"synthetic": False}, ["0048/000001", "0059/000010"]) == "test"
    assert bop_split({"synthetic": False}, ["0000/000001", "0002/000020"]) == "train-real"  # ycbv_real's frames
    assert bop_split({"synthetic": True}, ["9048/000001"]) == "synt"
    assert bop_split({"synthetic": False}, ["0000/000001", "0050/000001"]) == "mixed"


def test_latex_names_its_packages_and_puts_the_caption_above(two_runs):
    from bench.report import LATEX_REQUIRES, load_run, table_one, table_one_latex

    tmp, (pert, gt) = two_runs
    runs = [load_run(pert.run_dir), load_run(gt.run_dir)]
    runs[1].label = "gt"
    tex = table_one_latex(table_one(runs), "a caption").splitlines()
    assert tex[0] == LATEX_REQUIRES and "booktabs" in tex[0] and "xcolor" in tex[0]
    assert tex.index(r"\caption{a caption}") < next(
        i for i, line in enumerate(tex) if line.startswith(r"\begin{tabular}")
    )
    text = "\n".join(tex)
    assert text.count("{") == text.count("}")
    # every command used is LaTeX's own or from the two packages named
    import re

    allowed = {
        "begin",
        "end",
        "centering",
        "caption",
        "toprule",
        "midrule",
        "bottomrule",
        "cmidrule",
        "multicolumn",
        "textcolor",
        "usepackage",
        "Delta",
        "_",
        "&",
        "%",
        "textbackslash",
        "\\",
    }  # the last: \\\\ ends a row
    used = set(re.findall(r"\\([A-Za-z]+|.)", "\n".join(tex[1:])))
    assert used <= allowed, used - allowed


def test_qualitative_figure_has_a_colour_legend_and_marks_missed_objects(two_runs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bench.report import load_run, qualitative_figure

    tmp, (pert, _) = two_runs
    r = load_run(pert.run_dir)
    first = r.instances.index[r.instances["key"] == r.instances["key"].iloc[0]]
    r.instances.loc[first[0], "status"] = "miss"  # as if the init had no estimate
    captured = {}
    real_savefig = plt.Figure.savefig

    def spy(fig, path, **kw):
        captured["fig"] = fig
        return real_savefig(fig, path, **kw)

    plt.Figure.savefig = spy
    try:
        path = qualitative_figure(r, tmp / "q" / "fig.png", n_frames=1)
    finally:
        plt.Figure.savefig = real_savefig
    fig = captured["fig"]
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == [
        "init pose outline",
        "refined pose outline",
        "ground truth outline",
        "ground truth of a missed object",
    ]
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert any(t.startswith("missed (no estimate") and r.instances.loc[first[0], "object"] in t for t in texts)
    assert path.stat().st_size > 10_000
