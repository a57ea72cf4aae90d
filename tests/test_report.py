"""bench report: Table I (several runs side by side, Δ = refined - init), LaTeX/Markdown/CSV, BOP CSV, figure."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from bench.inits import read_bop_csv
from bench.inits.bop import bop_model_center
from bench.report import report
from bench.runner import RunConfig, run

torch.set_num_threads(1)
YCBV = Path(__file__).resolve().parents[1].parent / "shared" / "ycbv"


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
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
    lab = "perturbed:10,0.02,1 [none]"
    all_row = table.set_index("object").loc["ALL"]
    assert all_row[f"{lab} | init ADD"] == pytest.approx(pert.merged.init_table.set_index("object").loc["ALL", "ADD"])
    assert all_row[f"{lab} | delta ADD"] == pytest.approx(0.0)           # none: refined = init
    assert all_row["gt [none] | init ADD-S"] > 99.0                       # GT as init scores ~100
    tex = paths["tex"].read_text()
    assert r"\toprule" in tex and r"\midrule" in tex
    assert "+0.0" not in tex and "-0.0" not in tex and " & 0.0 & " in tex   # a zero delta: plain, uncoloured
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
    assert path.name == "arc6d-perturbed-10-0.02-1-none_ycbv-test.csv"       # BOP's METHOD_DATASET-SPLIT.csv


def test_bop_export_round_trips_through_bench_eval(two_runs, capsys):
    """bench eval --init bop:<export> scores the refined poses exactly as the run did."""
    from bench.cli import main

    tmp, (pert, _) = two_runs
    paths = report([pert.run_dir], tmp / "rep2", figure_frames=0)
    keys = pert.merged.info["config"]["keyframes"]
    assert main(["eval", "--data-root", str(YCBV), "--keyframes", keys, "--init",
                 f"bop:{paths['bop:perturbed:10,0.02,1 [none]']}", "--out", str(tmp / "ev")]) == 0
    got = pd.read_csv(tmp / "ev" / "table.csv").set_index("object")
    want = pert.merged.refined_table.set_index("object")
    for row in ("ALL", "MEAN"):
        assert got.loc[row, "ADD"] == pytest.approx(want.loc[row, "ADD"], abs=1e-6)
        assert got.loc[row, "ADD-S"] == pytest.approx(want.loc[row, "ADD-S"], abs=1e-6)


def test_table_one_keeps_adds_and_2cm_and_shows_a_shared_init_once(two_runs):
    from bench.report import load_run, table_one, table_one_latex, table_one_markdown

    tmp, (pert, gt) = two_runs
    same = [load_run(pert.run_dir), load_run(pert.run_dir)]            # two runs refining the same init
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
    assert md_diff.count("init ADD-S") == 2                             # different inits: one block each
