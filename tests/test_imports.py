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
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True, timeout=300
    )
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize(
    "statement", ["import refiner", "import refiner.refine, refiner.loss, refiner.optim", "import metrics"]
)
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
    loaded = _loaded_after(
        "import bench.cli; bench.cli.build_parser(['eval']); import bench.datasets.gt_cache, "
        "bench.inits.result_cache, bench.scoring, bench.tables_io, metrics"
    )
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
    loaded = _loaded_after(
        "import bench.cli; bench.cli.build_parser(['run']); import bench.synth, bench.pipeline, "
        "bench.mesh_cache, bench.runner.worker, bench.abstractions"
    )
    assert {"bench.synth", "bench.mesh_cache"} <= loaded and "trimesh" not in loaded


def _import_graph(packages=("bench", "refiner", "metrics", "data_manifests")) -> dict[str, set[str]]:
    """Module -> the project modules it imports (at the top or inside functions), from the source."""
    import ast

    files = {}
    for package in packages:
        for f in sorted((REPO / package).rglob("*.py")):
            name = ".".join(f.relative_to(REPO).with_suffix("").parts)
            files[name.removesuffix(".__init__")] = f
    graph: dict[str, set[str]] = {}
    for name, f in files.items():
        pkg = name if f.name == "__init__.py" else name.rpartition(".")[0]
        deps = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                deps |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    base = ".".join(parts + ([node.module] if node.module else []))
                subs = {f"{base}.{a.name}" for a in node.names} & files.keys()
                deps |= subs if subs and len(subs) == len(node.names) else {base} | subs
        graph[name] = {d for d in deps if d in files and d != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_sees_a_circle():
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]


def test_no_import_circle():
    """No two modules import each other, directly or through others (a package's ``__init__`` re-exporting its
    submodules is no circle: ``from . import x`` names the submodule)."""
    graph = _import_graph()
    assert "bench.abstractions" in graph["bench.pipeline"]  # the pipeline holds its abstraction
    assert "bench.pipeline" not in graph["bench.abstractions"]  # and the abstraction never the pipeline
    assert _cycles(graph) == []
