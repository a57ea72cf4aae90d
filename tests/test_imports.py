"""The layering: ``refiner`` and ``metrics`` never import ``bench``, and ``metrics`` never imports torch.

Each check runs in a fresh interpreter, so modules this test session already loaded do not hide an import.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _loaded_after(statement: str) -> set[str]:
    code = f"import json, sys\n{statement}\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True,
                         timeout=300)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("statement", ["import refiner", "import refiner.refine, refiner.loss, refiner.optim",
                                       "import metrics"])
def test_library_never_imports_bench(statement):
    loaded = _loaded_after(statement)
    assert not {m for m in loaded if m == "bench" or m.startswith("bench.")}


def test_metrics_never_imports_torch():
    loaded = _loaded_after("import metrics")
    assert "metrics" in loaded and "torch" not in loaded


def test_presets_and_run_config_stay_torch_free():
    loaded = _loaded_after("import refiner.presets, bench.runner.config")
    assert "torch" not in loaded


def test_eval_command_path_stays_light():
    """``bench eval`` start-up: its modules (parser, readers, caches, scoring) load neither torch nor trimesh
    (via ``bench.synth``), matplotlib nor scipy.spatial (a few tenths of a second each), nor pandas (imported
    while the scoring threads run)."""
    loaded = _loaded_after("import bench.cli; bench.cli.build_parser(['eval']); import bench.datasets.gt_cache, "
                           "bench.inits.result_cache, bench.scoring, bench.tables_io, metrics")
    heavy = {"torch", "trimesh", "matplotlib", "scipy.spatial", "bench.synth", "refiner.render", "pyrender", "pandas"}
    assert "bench.eval" in loaded and not heavy & loaded


def test_metrics_loads_its_pandas_tables_on_first_use():
    loaded = _loaded_after("import metrics; metrics.add")
    assert "pandas" not in loaded and "metrics.tables" not in loaded
    loaded = _loaded_after("import metrics; metrics.auc_table; from metrics import basin_table")
    assert {"pandas", "metrics.tables", "metrics.basin"} <= loaded


def test_run_command_path_does_not_import_trimesh():
    """``bench run`` imports ``bench.synth`` (the default dataset) and reads its meshes from the mesh cache:
    trimesh (about 0.8 s with scipy.spatial) loads only to sample a scene or to parse a model the first time."""
    loaded = _loaded_after("import bench.cli; bench.cli.build_parser(['run']); import bench.synth, bench.pipeline, "
                           "bench.mesh_cache, bench.runner.worker, bench.abstractions")
    assert {"bench.synth", "bench.mesh_cache"} <= loaded and "trimesh" not in loaded
