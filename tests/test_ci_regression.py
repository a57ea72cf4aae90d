"""CI regression: the DEFAULT method on the main job's first 12 frames (PoseCNN-like init, embedded synthetic
benchmark) stays within the stated tolerance of results/ci_baseline.json and keeps its gain over the init
(regenerate: python -m bench.runner.ci)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from bench.runner.ci import BASELINE, RGBD_RUN, TEXTURE_ABSTRACTION, TEXTURE_RUN, ci_config, ci_run, scores

torch.set_num_threads(1)
pytestmark = [pytest.mark.slow, pytest.mark.gl, pytest.mark.shared]


def test_ci_regression(tmp_path):
    baseline = json.loads(BASELINE.read_text())
    regenerate = f"regenerate the baseline with `{baseline['command']}`"
    config = ci_config()
    assert config.abstraction == baseline["abstraction"], (
        f"the default method is now {config.abstraction!r}, the baseline used {baseline['abstraction']!r}: {regenerate}"
    )
    assert Path(config.data_root).name == baseline["dataset_name"], (
        f"the default dataset is now {Path(config.data_root).name}, the baseline used {baseline['dataset_name']}: "
        f"{regenerate}"
    )
    _, merged, _ = ci_run(tmp_path / "run", workers=2)
    got = scores(merged)
    tol = baseline["tolerance_auc"]
    for name, want in baseline["scores"]["init"].items():  # same data and init files
        assert got["init"][name] == pytest.approx(want, abs=1e-3), name
    for name, want in baseline["scores"]["refined"].items():
        assert abs(got["refined"][name] - want) <= tol, (
            f"refined {name}: {got['refined'][name]:.2f} vs baseline {want:.2f} ± {tol}"
        )
    for metric, gain in baseline["min_gain"].items():
        for row in ("MEAN", "ALL"):
            name = f"{metric} {row}"
            assert got["refined"][name] - got["init"][name] >= gain, (name, got["refined"][name], got["init"][name])
    assert (merged.instances["status"] != "error").all()


@pytest.mark.parametrize(
    "block_name, abstraction, run_spec",
    [("rgbd_posecnn", None, RGBD_RUN), ("texture_posecnn", TEXTURE_ABSTRACTION, TEXTURE_RUN)],
    ids=["rgbd", "texture"],
)
def test_ci_gain_on_posecnn(tmp_path, block_name, abstraction, run_spec):
    """The RGB-D method (preset rgbd) and the texture abstraction keep their gains on the main job's PoseCNN-like
    init (12 frames)."""
    block = json.loads(BASELINE.read_text())[block_name]
    _, merged, _ = ci_run(tmp_path / block_name, workers=2, abstraction=abstraction, run_spec=run_spec)
    got = scores(merged)
    for name, want in block["scores"]["init"].items():
        assert got["init"][name] == pytest.approx(want, abs=1e-3), name
    for name, want in block["scores"]["refined"].items():
        assert abs(got["refined"][name] - want) <= 2.0, (
            f"{block_name} refined {name}: {got['refined'][name]:.2f} vs {want:.2f}"
        )
    for metric, gain in block["min_gain"].items():
        for row in ("MEAN", "ALL"):
            name = f"{metric} {row}"
            assert got["refined"][name] - got["init"][name] >= gain, (name, got["refined"][name], got["init"][name])
    assert (merged.instances["status"] != "error").all()
