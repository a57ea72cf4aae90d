"""The depth term in bench: --depth-weight / preset rgbd in the run hash, the depth-only baseline
(--abstraction none with a depth weight refines), and the clear error for a frame without a depth image."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch

from bench.errors import InputError
from bench.pipeline import build_pipeline, effective_depth_weight
from bench.runner import RunConfig, add_run_arguments, config_from_args
from bench.runner.config import config_hash

torch.set_num_threads(1)


def _args(*argv):
    p = argparse.ArgumentParser()
    add_run_arguments(p)
    return p.parse_args(["--init", "gt", *argv])


def test_depth_weight_and_rgbd_preset_are_part_of_the_run_hash(tmp_path):
    root = str(tmp_path)
    base = RunConfig(init="gt", data_root=root)
    weighted = RunConfig(init="gt", data_root=root, extra=(("depth_weight", 2.0),))
    rgbd = RunConfig(init="gt", data_root=root, refine_preset="rgbd")
    assert len({config_hash(base), config_hash(weighted), config_hash(rgbd)}) == 3
    assert effective_depth_weight(base) == 0.0 and effective_depth_weight(weighted) == 2.0
    from refiner.refine import REFINE_PRESETS

    assert effective_depth_weight(rgbd) == REFINE_PRESETS["rgbd"]["depth_weight"] > 0
    # --depth-weight overrides the preset's, also to 0 (rgbd's optimiser without depth).
    assert (
        effective_depth_weight(
            RunConfig(init="gt", data_root=root, refine_preset="rgbd", extra=(("depth_weight", 0.0),))
        )
        == 0.0
    )


def test_depth_weight_argument(tmp_path):
    cfg = config_from_args(_args("--data-root", str(tmp_path), "--depth-weight", "0.5"))
    assert cfg.extra_value("depth_weight") == 0.5
    assert config_from_args(_args("--data-root", str(tmp_path))).extra_value("depth_weight") is None
    with pytest.raises(InputError, match="--depth-weight"):
        config_from_args(_args("--data-root", str(tmp_path), "--depth-weight", "-1"))
    with pytest.raises(InputError, match="--depth-weight"):
        config_from_args(_args("--data-root", str(tmp_path), "--depth-weight", "nan"))


@pytest.mark.gl
def test_frame_without_depth_image_is_one_clear_line(ycbv_root, tmp_path, capsys):
    """The public YCB-Video keyframes have no images: with the depth term on, `bench run` stops up front
    with one line naming the depth file and the option (exit 2); without it, `none` still runs."""
    from bench.cli import main

    rc = main(
        [
            "run",
            "--data-root",
            str(ycbv_root),
            "--init",
            "gt",
            "--limit",
            "1",
            "--abstraction",
            "none",
            "--depth-weight",
            "1",
            "--out",
            str(tmp_path / "run"),
            "--workers",
            "1",
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "-depth.png" in err and "--depth-weight" in err
    assert "Traceback" not in err


@pytest.mark.slow
@pytest.mark.gl
def test_depth_only_baseline_refines_on_synthetic_depth(tmp_path):
    """--abstraction none with a depth weight refines (iterations > 0) with the depth term alone and brings
    perturbed poses closer to the GT on a frame of the embedded synthetic default (noise-free depth);
    without the weight it is the identity."""
    from bench.datasets import resolve_data_root

    root = resolve_data_root(None)
    keys = tmp_path / "keys.txt"
    keys.write_text((root / "image_sets" / "keyframe.txt").read_text().split()[0] + "\n")
    common = dict(
        init="perturbed:5,0.02,3",
        data_root=str(root),
        keyframes=str(keys),
        abstraction="none",
        iterations=20,
        refine_preset="rgbd",
    )
    p = build_pipeline(RunConfig(**common, extra=(("depth_weight", 1.0),)))
    assert p.describe()["refines"] is True and p.describe()["depth_weight"] == 1.0
    frame = p.dataset.frame(0)
    est = p.init.estimates(frame)
    res = {r.class_id: r for r in p.refine_frame(frame, est)}
    err0 = [np.linalg.norm(est[o.class_id][:3, 3] - o.T_cam_obj[:3, 3]) for o in frame.objects]
    err1 = [np.linalg.norm(res[o.class_id].T_refined[:3, 3] - o.T_cam_obj[:3, 3]) for o in frame.objects]
    assert all(r.iterations == 20 for r in res.values())
    assert np.median(err1) < 0.5 * np.median(err0), (err0, err1)
    ident = build_pipeline(RunConfig(**common, extra=(("depth_weight", 0.0),)))
    assert ident.describe()["refines"] is False
    assert all(r.iterations == 0 for r in ident.refine_frame(frame, est))


def test_run_caption_says_depth():
    from bench.runner.merge import method_caption

    def info(abstraction, pipeline):
        return {
            "config": {"abstraction": abstraction, "init": "posecnn", "iterations": 50, "data_root": "/d", "seed": 0},
            "inputs": {"pipeline": pipeline},
            "synthetic": True,
            "plan": {"n_frames": 24},
            "config_hash": "abc",
        }

    assert "NO refinement" in method_caption(info("none", {"refines": False}))
    depth_only = method_caption(info("none", {"refines": True, "depth_weight": 0.3}))
    assert "DEPTH ONLY" in depth_only and "0.3" in depth_only and "50 iterations" in depth_only
    assert "learned abstraction + depth (weight 0.3)" in method_caption(info("learned", {"depth_weight": 0.3}))
