"""Every output made on synthetic data says SYNTHETIC: bench eval (console, md, csv provenance), a run's tables,
basin tables, Table I and the BOP CSV (provenance files beside the CSVs); preview.png in test_synth_dataset."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import bench.synth as synth
from bench.tables_io import SYNTHETIC_LABEL, provenance_path

pytestmark = pytest.mark.gl
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def data(tmp_path_factory, ycbv_models) -> Path:
    return synth.generate(
        tmp_path_factory.mktemp("marks") / "synth",
        scenes=1,
        frames_per_scene=2,
        seed=1,
        width=160,
        height=120,
        models_root=ycbv_models,
        progress=False,
    )


def _marked(path: Path) -> bool:
    return SYNTHETIC_LABEL in path.read_text(encoding="utf-8")


def _no_local_path(path: Path, data: Path) -> bool:
    return str(data) not in path.read_text(encoding="utf-8")


def test_bench_eval_console_md_and_csv_provenance(data, tmp_path, capsys, monkeypatch):
    from bench.cli import main

    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path / "cache"))  # entries keyed by a temporary path: not the user's
    out = tmp_path / "eval"
    assert main(["eval", "--data-root", str(data), "--init", "gt", "--out", str(out)]) == 0
    assert SYNTHETIC_LABEL in capsys.readouterr().out
    assert _marked(out / "table.md") and _marked(out / "table.tex")
    assert _marked(provenance_path(out / "table.csv")) and _no_local_path(out / "table.md", data)


def test_run_tables_basin_report_and_bop(data, tmp_path):
    from bench.basin import basin
    from bench.report import report
    from bench.runner import RunConfig, run

    cfg = {"data_root": str(data), "abstraction": "none", "iterations": 0, "seed": 2}
    res = run(RunConfig(init="perturbed:10,0.02,0", **cfg), tmp_path / "run", workers=1, progress=False, quiet=True)
    for part in ("init", "refined"):
        table = res.run_dir / part / "table.csv"
        assert _marked(table.with_suffix(".md")) and _marked(provenance_path(table))
        assert _no_local_path(provenance_path(table), data)
    b = basin("rot", tmp_path / "basin", RunConfig(init="gt", **cfg), workers=1, progress=False, quiet=True)
    assert _marked(b.paths["md"]) and _marked(b.paths["provenance"]) and SYNTHETIC_LABEL in b.caption
    assert b.paths["provenance"] == provenance_path(b.paths["csv"])
    paths = report([res.run_dir], tmp_path / "report", figure_frames=0)
    assert _marked(paths["md"]) and _marked(paths["provenance"])
    bop = next(p for k, p in paths.items() if k.startswith("bop:"))
    assert _marked(provenance_path(bop))
