"""Refinement on real-image inputs: the depth-only baseline under every preset, and frames without label
images (an own capture, a dataset copy without -label.png) refining with the learned abstraction."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from real_frames_copy import real_frames_copy

from bench.runner import RunConfig
from refiner.presets import PRESET_NAMES

torch.set_num_threads(1)
SHARED = Path(__file__).resolve().parents[2] / "shared"
REAL = SHARED / "ycbv_real"
MODELS = SHARED / "ycbv" / "models"


@pytest.mark.gl
@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_depth_only_baseline_runs_with_every_preset(tmp_path, preset):
    """--abstraction none --depth-weight 1 refines under any preset (the default's mask-robust loss needs an
    observed mask, which `none` has not: those terms are off, the depth term alone moves the poses)."""
    from bench.datasets import resolve_data_root
    from bench.pipeline import build_pipeline

    root = resolve_data_root(None)
    keys = tmp_path / "keys.txt"
    keys.write_text((root / "image_sets" / "keyframe.txt").read_text().split()[0] + "\n")
    p = build_pipeline(
        RunConfig(
            init="perturbed:5,0.02,3",
            data_root=str(root),
            keyframes=str(keys),
            abstraction="none",
            iterations=6,
            refine_preset=preset,
            extra=(("accept_check", False), ("depth_weight", 1.0)),
        )
    )
    frame = p.dataset.frame(0)
    est = p.init.estimates(frame)
    res = p.refine_frame(frame, est)
    assert all(r.status == "ok" and r.iterations == 6 for r in res)
    moved = [np.abs(r.T_refined - r.T_init).max() for r in res]
    assert min(moved) > 1e-5, moved


def _labelless_copy(tmp_path: Path, frames: int) -> Path:
    """The first ``frames`` frames of real video 0000 without their -label.png (colour, depth, meta linked)."""
    return real_frames_copy(tmp_path / "capture", frames, labels=False)


@pytest.mark.gl
@pytest.mark.skipif(
    not (REAL / "data" / "0000").is_dir() or not MODELS.is_dir(),
    reason="needs ../shared/ycbv_real and ../shared/ycbv/models",
)
def test_frames_without_labels_refine_with_the_learned_abstraction(tmp_path, capsys):
    from bench.cli import main
    from bench.pipeline import default_checkpoint

    if default_checkpoint() is None:
        pytest.skip("needs the reference checkpoint")
    root = _labelless_copy(tmp_path, 1)
    assert not any(root.rglob("*-label.png"))
    out = tmp_path / "run"
    rc = main(
        [
            "run",
            "--data-root",
            str(root),
            "--init",
            "perturbed:15,0.02",
            "--abstraction",
            "learned",
            "--iterations",
            "3",
            "--out",
            str(out),
            "--workers",
            "1",
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 0, err
    inst = pd.read_parquet(out / "instances.parquet")
    assert len(inst) == 3 and (inst["status"] == "ok").all() and (inst["iterations"] == 3).all()
    assert (inst["accept_basis"] == "depth+edge").all()  # the frame's depth and colour images are the evidence
