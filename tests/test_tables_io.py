"""Table writers: CSV read back at full precision, Markdown pipe table, booktabs LaTeX, coloured deltas (one
formatting for every table)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bench.tables_io import write_table
from metrics import auc_table, basin_table

NAMES = ["002_master_chef_can", "024_bowl"]


@pytest.fixture
def table() -> pd.DataFrame:
    inst = pd.DataFrame({"class_id": [1, 2, 2], "add": [0.0123, np.inf, 0.07], "adds": [0.01, 0.03, 0.0456]})
    return auc_table(inst, NAMES, symmetric={2})


def test_csv_has_a_fixed_precision(tmp_path, table):
    from bench.tables_io import CSV_DECIMALS

    paths = write_table(table, tmp_path / "out")
    assert sorted(p.name for p in paths.values()) == ["table.csv", "table.md", "table.tex"]
    back = pd.read_csv(paths["csv"])
    assert list(back.columns) == ["object", "ADD", "ADD-S", "ADD(-S)", "<2cm"]
    pd.testing.assert_frame_equal(back, table, check_exact=False, atol=0.5 * 10**-CSV_DECIMALS, rtol=0)
    for line in paths["csv"].read_text().splitlines()[1:]:  # every number with exactly CSV_DECIMALS decimals
        assert all(len(cell.split(".")[1]) == CSV_DECIMALS for cell in line.split(",")[1:]), line
    assert not list((tmp_path / "out").glob("*.tmp"))


def test_markdown_is_a_pipe_table_rounded_to_one_decimal(tmp_path, table):
    md = write_table(table, tmp_path, stem="t")["md"].read_text().splitlines()
    assert md[0] == "| object | ADD | ADD-S | ADD(-S) | <2cm |"
    assert md[1] == "|:---|---:|---:|---:|---:|"
    assert len(md) == 2 + len(table)
    expected = f"| 024_bowl | {table.loc[1, 'ADD']:.1f} | {table.loc[1, 'ADD-S']:.1f} |"
    assert md[3].startswith(expected)
    assert md[-1].startswith("| MEAN |")


def test_latex_uses_booktabs_escapes_and_rules_before_all(tmp_path, table):
    tex = write_table(table, tmp_path, caption="PoseCNN+ICP on 2949 keyframes", label="tab:icp")["tex"].read_text()
    lines = tex.splitlines()
    for rule in (
        r"\toprule",
        r"\bottomrule",
        r"\begin{tabular}{lrrrr}",
        r"\caption{PoseCNN+ICP on 2949 keyframes}",
        r"\label{tab:icp}",
    ):
        assert rule in lines
    assert r"object & ADD & ADD-S & ADD(-S) & $<$2cm \\" in lines
    assert r"002\_master\_chef\_can" in tex and "002_master" not in tex
    i_all = next(i for i, line in enumerate(lines) if line.startswith("ALL &"))
    assert lines[i_all - 1] == r"\midrule"
    assert lines[i_all + 1].startswith("MEAN &")  # no rule between ALL and MEAN
    assert lines.count(r"\midrule") == 2


def test_integer_and_nan_cells(tmp_path):
    t = basin_table([1.0, 2.0], [0.05, 0.01], [0.05, 0.01], [0, 5, 10])
    paths = write_table(t, tmp_path, stem="basin")
    md = paths["md"].read_text().splitlines()
    assert md[2] == "| (0-5] | 2 | 95.0 | 95.0 |"  # [.01, .05]: (.01*.5 + .04*1 + .05*1) / .1 = 0.95
    assert md[3] == "| (5-10] | 0 | -- | -- |"
    assert pd.read_csv(paths["csv"])["count"].tolist() == [2, 0]


def test_signed_deltas_are_coloured_and_zero_is_plain():
    from bench.tables_io import format_signed, format_value, latex_delta

    assert latex_delta(1.5) == r"\textcolor{green!50!black}{+1.5}"
    assert latex_delta(-2.0) == r"\textcolor{red}{-2.0}"
    assert latex_delta(0.04) == latex_delta(-0.04) == "0.0"  # rounds to zero: neither gain nor loss
    assert latex_delta(float("nan")) == format_signed(float("inf")) == "--"
    assert format_value(-0.04) == "0.0" and format_value(12.345) == "12.3"


def test_bad_input(tmp_path, table):
    with pytest.raises(ValueError, match="label column"):
        write_table(table[["object"]], tmp_path)
    with pytest.raises(ValueError, match="stem"):
        write_table(table, tmp_path, stem="a/b")


def test_caption_spec_names_no_local_folder():
    from bench.tables_io import caption_spec

    assert (
        caption_spec("simple:/work/shared/x/results/posecnn,missing=miss") == "simple:.../results/posecnn,missing=miss"
    )
    assert caption_spec("bop:/tmp/a.csv") == "bop:.../tmp/a.csv"
    assert caption_spec("simple:../shared/res") == "simple:../shared/res" and caption_spec("posecnn") == "posecnn"
