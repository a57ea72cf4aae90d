"""bench.eval: per-instance rows, the written outputs, and the CLI's error handling."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import scipy.io

import metrics
from bench.cli import main as cli_main
from bench.datasets import YCBVideo
from bench.datasets.ycbv_write import write_meta_mat
from bench.eval import INSTANCE_COLUMNS, evaluate
from bench.inits import load_init
from refiner.geometry import axis_angle_to_rot, rot_to_quat

K = np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1.0]])
CLASSES = ["002_master_chef_can", "003_cracker_box", "004_sugar_box"]
KEYS = ["0048/000001", "0048/000002"]


@pytest.fixture
def root(tmp_path, monkeypatch):
    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path / "cache"))  # entries keyed by a temporary path: not the user's
    root = tmp_path / "ds"
    (root / "image_sets").mkdir(parents=True)
    (root / "image_sets" / "classes.txt").write_text("\n".join(CLASSES) + "\n")
    (root / "image_sets" / "keyframe.txt").write_text("\n".join(KEYS) + "\n")
    write_meta_mat(root / "data" / f"{KEYS[0]}-meta.mat", [1, 2], np.stack([np.eye(4), np.eye(4)]), K)
    write_meta_mat(root / "data" / f"{KEYS[1]}-meta.mat", [3], np.eye(4)[None], K)
    for i, name in enumerate(CLASSES):
        (root / "models" / name).mkdir(parents=True)
        np.savetxt(root / "models" / name / "points.xyz", np.random.default_rng(i).normal(scale=0.03, size=(40, 3)))
    # simple results: class 1 shifted 1 cm in x, class 2 missing, class 3 rotated 10 degrees about z
    res = root / "res"
    res.mkdir()
    R10 = axis_angle_to_rot(np.array([0, 0, 1.0]), np.deg2rad(10))
    scipy.io.savemat(
        str(res / "0000.mat"), {"class_ids": np.array([[1]]), "poses": np.array([[1.0, 0, 0, 0, 0.01, 0, 0]])}
    )
    scipy.io.savemat(
        str(res / "0001.mat"),
        {"class_ids": np.array([[3]]), "poses": np.concatenate([rot_to_quat(R10), np.zeros(3)])[None]},
    )
    return root


def test_evaluate_rows(root):
    ds = YCBVideo(root)
    inst = evaluate(ds, load_init(f"simple:{root / 'res'}", ds))
    assert list(inst.columns) == INSTANCE_COLUMNS and len(inst) == 3
    assert list(inst["object"]) == CLASSES and list(inst["key"]) == [KEYS[0], KEYS[0], KEYS[1]]
    np.testing.assert_allclose(
        inst.loc[0, ["add", "trans_err_m", "rot_err_deg"]].to_numpy(float), [0.01, 0.01, 0], atol=1e-12
    )
    assert (
        not inst.loc[1, "found"]
        and np.isinf(inst.loc[1, ["add", "adds", "rot_err_deg", "trans_err_m"]].to_numpy(float)).all()
    )
    assert np.isnan(inst.loc[1, "init_qw"])
    assert inst.loc[2, "rot_err_deg"] == pytest.approx(10.0)
    pts = ds.model_points(3)
    R10 = axis_angle_to_rot(np.array([0, 0, 1.0]), np.deg2rad(10))
    expected_add = np.linalg.norm(pts @ R10.T - pts, axis=1).mean()
    assert inst.loc[2, "add"] == pytest.approx(expected_add, rel=1e-12)
    assert 0 < inst.loc[2, "adds"] <= inst.loc[2, "add"]
    np.testing.assert_allclose(inst.loc[0, ["init_qw", "init_tx"]].to_numpy(float), [1.0, 0.01])


def test_cli_writes_tables_parquet_and_config(root, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli_main(["eval", "--data-root", str(root), "--init", f"simple:{root / 'res'}", "--out", str(out)])
    assert rc == 0
    table = pd.read_csv(out / "table.csv")
    assert list(table.columns) == ["object", "ADD", "ADD-S", "ADD(-S)", "<2cm"]
    assert list(table["object"]) == CLASSES + ["ALL", "MEAN"]
    assert table.set_index("object").loc["003_cracker_box", "ADD"] == 0.0  # the only instance is a miss
    inst = pd.read_parquet(out / "instances.parquet")
    ds = YCBVideo(root)
    expected = metrics.auc_table(evaluate(ds, load_init(f"simple:{root / 'res'}", ds)), CLASSES)
    np.testing.assert_allclose(
        table[["ADD", "ADD-S"]].to_numpy(), expected[["ADD", "ADD-S"]].to_numpy(), rtol=0, atol=5e-5
    )  # the CSV's four decimals
    assert len(inst) == 3
    config = json.loads((out / "config.json").read_text())
    assert config["init"]["files"] == 2 and len(config["init"]["sha256"]) == 64
    assert config["manifest"]["name"] == "ycbv_test.json" and config["keyframes_match_manifest"] is False
    assert (out / "table.md").is_file() and "toprule" in (out / "table.tex").read_text()
    assert "ALL" in capsys.readouterr().out


def test_cli_symmetric_bop_changes_master_chef_can(root, tmp_path):
    out_p, out_b = tmp_path / "p", tmp_path / "b"
    args = ["eval", "--data-root", str(root), "--init", "perturbed:20,0.005,1"]
    assert cli_main(args + ["--out", str(out_p)]) == 0
    assert cli_main(args + ["--out", str(out_b), "--symmetric", "bop"]) == 0
    p = pd.read_csv(out_p / "table.csv").set_index("object")
    b = pd.read_csv(out_b / "table.csv").set_index("object")
    assert p.loc["002_master_chef_can", "ADD(-S)"] == p.loc["002_master_chef_can", "ADD"]
    assert b.loc["002_master_chef_can", "ADD(-S)"] == b.loc["002_master_chef_can", "ADD-S"]


@pytest.mark.parametrize("make_bad", ["missing_file", "corrupt_meta", "bad_spec"])
def test_cli_input_error_is_one_line_exit_2(root, tmp_path, capsys, make_bad):
    spec = f"simple:{root / 'res'}"
    if make_bad == "missing_file":
        (root / "res" / "0001.mat").unlink()
    elif make_bad == "corrupt_meta":
        (root / "data" / "0048" / "000002-meta.mat").write_bytes(b"junk")
    else:
        spec = "bogus:1"
    rc = cli_main(["eval", "--data-root", str(root), "--init", spec, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("bench eval: error:")
    if make_bad == "missing_file":
        assert "0001.mat" in err
    elif make_bad == "corrupt_meta":
        assert "000002-meta.mat" in err and "corrupt" in err


def test_cli_limit_and_accuracy_curves(root, tmp_path, capsys):
    from bench.curves import accuracy_curve

    out = tmp_path / "lim"
    assert (
        cli_main(
            [
                "eval",
                "--data-root",
                str(root),
                "--init",
                f"simple:{root / 'res'}",
                "--out",
                str(out),
                "--limit",
                "1",
                "--plot",
            ]
        )
        == 0
    )
    assert len(pd.read_parquet(out / "instances.parquet")) == 2  # only the first keyframe's objects
    assert json.loads((out / "config.json").read_text())["num_keyframes"] == 1
    assert "1 keyframes" in (out / "table.provenance.txt").read_text()
    assert (out / "accuracy_curves.png").stat().st_size > 10_000 and (out / "accuracy_curves.pdf").is_file()
    t, acc = accuracy_curve([0.01, np.inf, 0.05, 0.2], max_threshold=0.1, points=11)
    np.testing.assert_allclose(acc[[0, 1, 4, 5, 10]], [0, 0.25, 0.25, 0.5, 0.5])  # misses stay in n
    assert cli_main(["eval", "--data-root", str(root), "--init", "gt", "--out", str(out), "--limit", "0"]) == 2
    assert "--limit" in capsys.readouterr().err


def test_markdown_and_console_show_the_count_per_row(root, tmp_path, capsys):
    out = tmp_path / "n"
    assert cli_main(["eval", "--data-root", str(root), "--init", f"simple:{root / 'res'}", "--out", str(out)]) == 0
    md = (out / "table.md").read_text().splitlines()
    head = next(line for line in md if line.startswith("| object"))
    assert head.startswith("| object | n | ADD |")
    assert any(line.startswith("| ALL | 3 |") for line in md) and any(
        line.startswith("| 002_master_chef_can | 1 |") for line in md
    )
    assert "can sit below every class row" in md[-1]
    assert list(pd.read_csv(out / "table.csv").columns)[:2] == ["object", "ADD"]  # the CSV keeps its columns
    printed = capsys.readouterr().out
    assert " n " in printed and "can sit below every class row" in printed
