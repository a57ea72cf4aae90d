"""A run whose abstraction was trained on another domain than its frames says so in one line, naming what to
use instead; the training domain is recorded in the checkpoint (absent: synthetic, every shipped network)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import bench.synth as synth
from bench.paths import DESCRIPTOR_CHECKPOINT, shared_dir
from refiner.training_defaults import DEFAULT_TRAINING_DOMAIN, TRAINING_DOMAINS, domain_covers

torch.set_num_threads(1)
SHARED = shared_dir()
REAL_SHARED = SHARED / "ycbv_real"
SHIPPED = DESCRIPTOR_CHECKPOINT


@pytest.fixture(scope="module")
def real(tmp_path_factory, shared_dir) -> Path:
    """../shared/ycbv_real with its models folder linked (the shared copy holds the link's target as a text file)."""
    root = tmp_path_factory.mktemp("real") / "ycbv_real"
    root.mkdir()
    for name in ("data", "image_sets"):
        (root / name).symlink_to(REAL_SHARED / name)
    (root / "models").symlink_to(SHARED / "ycbv" / "models")
    return root


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory, ycbv_models) -> Path:
    return synth.generate(
        tmp_path_factory.mktemp("domain") / "synth",
        scenes=1,
        frames_per_scene=1,
        seed=1,
        width=160,
        height=120,
        models_root=ycbv_models,
        progress=False,
    )


def _pipeline(root: Path, abstraction: str = "learned", checkpoint: Path | None = None):
    from bench.pipeline import build_pipeline
    from bench.runner import RunConfig

    extra = () if checkpoint is None else (("checkpoint", str(checkpoint)),)
    return build_pipeline(
        RunConfig(init="perturbed:15,0.02", data_root=str(root), abstraction=abstraction, extra=extra)
    )


def test_domains_and_what_they_cover():
    assert DEFAULT_TRAINING_DOMAIN == "synthetic" and set(TRAINING_DOMAINS) == {"synthetic", "real", "synthetic+real"}
    assert domain_covers("synthetic+real", "real") and domain_covers("synthetic+real", "synthetic")
    assert not domain_covers("synthetic", "real") and not domain_covers("real", "synthetic")
    with pytest.raises(ValueError):
        domain_covers("sim", "real")


def test_shipped_checkpoints_count_as_synthetic_and_a_recorded_domain_is_read(tmp_path):
    from refiner.abstraction.training import checkpoint_training_domain

    assert checkpoint_training_domain(SHIPPED) == "synthetic"  # no field: synthetic
    state = torch.load(SHIPPED, map_location="cpu", weights_only=True)
    state["extra"] = {**state.get("extra", {}), "training_domain": "real"}
    torch.save(state, tmp_path / "real_net.pt")
    assert checkpoint_training_domain(tmp_path / "real_net.pt") == "real"
    state["extra"]["training_domain"] = "cartoon"
    torch.save(state, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="training domain"):
        checkpoint_training_domain(tmp_path / "bad.pt")


def test_training_records_the_domain_of_its_data(tmp_path):
    from types import SimpleNamespace

    from bench.train import training_domain
    from refiner.training_defaults import domain_union

    assert training_domain(None, stream=True) == "synthetic"
    assert training_domain(SimpleNamespace(synthetic=True), stream=False) == "synthetic"
    assert training_domain(SimpleNamespace(synthetic=False), stream=False) == "synthetic+real"
    # real frames mixed into the stream (--real-root) are seen too
    assert training_domain(None, stream=True, real_root=tmp_path) == "synthetic+real"
    # a fine-tuned network keeps what its start had seen: the shipped (synthetic) one adds nothing
    assert training_domain(None, stream=True, init_weights=SHIPPED) == "synthetic"
    state = torch.load(SHIPPED, map_location="cpu", weights_only=True)
    state["extra"] = {**state.get("extra", {}), "training_domain": "real"}
    torch.save(state, tmp_path / "real_net.pt")
    assert training_domain(None, stream=True, init_weights=tmp_path / "real_net.pt") == "synthetic+real"
    assert domain_union("real") == "real" and domain_union("synthetic", "synthetic+real") == "synthetic+real"


def test_warning_on_real_frames_only(real, synthetic, tmp_path):
    import shutil

    from bench.runner.run import pipeline_domain_warning

    warning = pipeline_domain_warning(_pipeline(real))
    assert warning is not None and "\n" not in warning
    assert "real frames" in warning and "synthetic frames only" in warning and "descriptor_net.pt" in warning
    assert "--abstraction none --depth-weight 1" in warning and "rgbd" in warning
    assert pipeline_domain_warning(_pipeline(synthetic)) is None
    assert pipeline_domain_warning(_pipeline(real, "oracle")) is None  # no network, nothing to warn
    # the reverse: a network trained on real frames only, run on SYNTHETIC frames
    ckpt = tmp_path / "real" / "descriptor_net.pt"
    ckpt.parent.mkdir()
    state = torch.load(SHIPPED, map_location="cpu", weights_only=True)
    state["extra"] = {**state.get("extra", {}), "training_domain": "real"}
    torch.save(state, ckpt)
    shutil.copytree(SHIPPED.parent / "fused", ckpt.parent / "fused")
    warning = pipeline_domain_warning(_pipeline(synthetic, checkpoint=ckpt))
    assert warning is not None and "SYNTHETIC frames" in warning and "real frames only" in warning
    state["extra"]["training_domain"] = "synthetic+real"
    torch.save(state, ckpt)
    both = _pipeline(real, checkpoint=ckpt)
    both.abstraction.segmentation_checkpoint = None  # only the descriptor network runs
    assert pipeline_domain_warning(both) is None


def test_bench_run_on_real_frames_prints_the_warning(real, tmp_path, capsys):
    from bench.cli import main

    rc = main(
        [
            "run",
            "--data-root",
            str(real),
            "--init",
            "perturbed:15,0.02",
            "--abstraction",
            "learned",
            "--limit",
            "1",
            "--iterations",
            "1",
            "--workers",
            "1",
            "--no-progress",
            "--out",
            str(tmp_path / "run"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 0
    lines = [line for line in err.splitlines() if "warning:" in line]
    assert len(lines) == 1 and lines[0].startswith("bench run: warning: these are real frames")


@pytest.mark.shared
def test_a_gt_run_that_refines_says_why_it_drifts(tmp_path, capsys):
    from bench.runner import RunConfig, run
    from bench.runner.run import GT_DRIFT_NOTE

    keys = tmp_path / "keys.txt"
    keys.write_text((SHARED / "ycbv" / "image_sets" / "keyframe.txt").read_text().split()[0] + "\n")
    cfg = {"data_root": str(SHARED / "ycbv"), "keyframes": str(keys), "iterations": 1}
    run(RunConfig(init="gt", abstraction="oracle", **cfg), tmp_path / "a", workers=1, progress=False)
    assert f"note: {GT_DRIFT_NOTE}" in capsys.readouterr().out and "bench eval --init gt" in GT_DRIFT_NOTE
    run(RunConfig(init="gt", abstraction="none", **cfg), tmp_path / "b", workers=1, progress=False)
    assert "note:" not in capsys.readouterr().out  # nothing refines: no drift to explain
