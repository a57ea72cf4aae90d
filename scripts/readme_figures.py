"""The two figures the README shows, written to docs/ (small PNGs):

- ``docs/basin_rot_learned.png``: the rotation basin of the committed learned-abstraction sweep
  (``results/basin_learned/basin_rot.parquet`` + ``config_rot.json``, SYNTHETIC synth-mini), re-tabulated and
  plotted by ``bench.basin`` (init beside refined, counts, small bins marked) without re-running it;
- ``docs/accuracy_curves_posecnn_icp.png``: ``bench eval --plot`` of the public PoseCNN+ICP results on the
  real YCB-Video ground truth in ``../shared`` (about 40 s).

Usage: ``python scripts/readme_figures.py`` from the repository root.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def basin_figure(out: Path) -> Path:
    from bench.basin import plot_basin, tabulate
    from bench.runner.merge import method_caption
    from bench.runner.shards import read_rows

    folder = REPO / "results" / "basin_learned"
    info = json.loads((folder / "config_rot.json").read_text())
    table = tabulate(read_rows(folder / "basin_rot.parquet"), "rot")
    caption = "basin (rot): " + method_caption(info) + " (committed sweep, re-plotted)"
    png, pdf = plot_basin(table, "rot", caption, out)
    pdf.unlink()
    return png


def curves_figure(out: Path) -> Path:
    import shutil

    from bench.cli import main

    os.chdir(REPO)   # relative paths, so the caption names no local folder
    results = "../shared/ycbv_public/akeaveny_densefusion/tools/YCB/matlab/results/posecnn"
    with tempfile.TemporaryDirectory() as tmp:
        assert main(["eval", "--data-root", "../shared/ycbv", "--init", f"simple:{results}",
                     "--out", tmp, "--plot"]) == 0
        shutil.copyfile(Path(tmp) / "accuracy_curves.png", out)
    return out


if __name__ == "__main__":
    docs = REPO / "docs"
    print(basin_figure(docs / "basin_rot_learned"))
    print(curves_figure(docs / "accuracy_curves_posecnn_icp.png"))
