"""The README's results and presets tables are what scripts/readme_tables.py writes from results/."""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("readme_tables", REPO / "scripts" / "readme_tables.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


readme_tables = _script()


def test_readme_tables_match_results():
    readme = (REPO / "README.md").read_text()
    assert readme_tables.render(readme, REPO / "results") == readme, (
        "README.md's tables differ from results/: run python scripts/readme_tables.py"
    )


def test_readme_is_short():
    assert len((REPO / "README.md").read_text().splitlines()) <= 250


def _copy_results(tmp_path: Path) -> Path:
    results = tmp_path / "results"
    for folder in readme_tables.RUNS:
        for name in ("config.json", "init/table.csv", "refined/table.csv"):
            (results / folder / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(REPO / "results" / folder / name, results / folder / name)
    return results


def test_a_changed_result_changes_the_readme(tmp_path):
    results = _copy_results(tmp_path)
    table = results / "synth_mini_posecnn_default" / "refined" / "table.csv"
    lines = table.read_text().splitlines()
    lines = [",".join(["MEAN", "99.0"] + line.split(",")[2:]) if line.startswith("MEAN,") else line for line in lines]
    table.write_text("\n".join(lines) + "\n")
    readme = tmp_path / "README.md"
    shutil.copyfile(REPO / "README.md", readme)
    assert readme_tables.main(["--check", "--readme", str(readme), "--results", str(results)]) == 1
    assert readme_tables.main(["--readme", str(readme), "--results", str(results)]) == 0
    text = readme.read_text()
    assert "→ 99.0 (" in text
    assert readme_tables.main(["--check", "--readme", str(readme), "--results", str(results)]) == 0
    assert text.count("readme_tables:results begin") == 1  # the markers stay, once


def test_every_preset_is_described(monkeypatch):
    presets = dict(readme_tables.PRESETS)
    presets.pop("robust")
    monkeypatch.setattr(readme_tables, "PRESETS", presets)
    with pytest.raises(SystemExit, match="describe every preset"):
        readme_tables.tables(REPO / "results")


def test_missing_markers_are_an_error(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("# no tables here\n")
    with pytest.raises(SystemExit, match="markers"):
        readme_tables.main(["--readme", str(readme)])
