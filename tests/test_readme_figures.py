"""Every figure the README shows is recorded in docs/figures.json with the settings it was made with, and
those equal the current defaults (else: remake it with `python scripts/readme_figures.py`)."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def figures():
    spec = importlib.util.spec_from_file_location("readme_figures", REPO / "scripts" / "readme_figures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def record() -> dict:
    return json.loads((REPO / "docs" / "figures.json").read_text())


def test_every_readme_figure_is_recorded(record):
    shown = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", (REPO / "README.md").read_text())
    assert shown and set(shown) <= set(record), set(shown) - set(record)
    for path in shown:
        assert (REPO / path).stat().st_size > 10_000


def test_recorded_settings_are_the_current_defaults(figures, record):
    stale = figures.stale_settings(record)
    assert not stale, "README figures out of date (run python scripts/readme_figures.py): " + "; ".join(stale)


def test_the_basin_record_matches_the_kept_sweep(figures, record):
    entry = record[figures.BASIN_FIGURE]
    assert entry["settings"] == figures.recorded_basin_settings(REPO / entry["results"])
    csv = (REPO / entry["results"] / "basin_rot.csv").read_text().splitlines()
    counts = [int(line.split(",")[1]) for line in csv[1:]]
    assert min(counts) >= entry["settings"]["min_count"]  # the default sweep fills every bin


def test_a_changed_default_makes_the_record_stale(figures, record):
    old = json.loads(json.dumps(record))
    old[figures.BASIN_FIGURE]["settings"]["refine_preset"] = "robust"  # a figure of an older default
    old[figures.BASIN_FIGURE]["settings"]["init"] = "perturbed:45,0,0"
    stale = figures.stale_settings(old)
    assert any("refine_preset 'robust' -> " in s for s in stale) and any("init " in s for s in stale)
    assert len(stale) == 2
