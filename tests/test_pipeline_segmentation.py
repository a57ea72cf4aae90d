"""How the pipeline makes the learned abstraction's observed label map, and that it enters the run hash."""

from __future__ import annotations

import pytest

from bench.paths import ycbv_dir
from refiner.abstraction.network import DescriptorNet
from refiner.abstraction.training import export_weights

YCBV = ycbv_dir()
pytestmark = pytest.mark.skipif(not (YCBV / "models").is_dir(), reason="needs ../shared/ycbv/models")


def _config(path, keys, **extra):
    from bench.runner import RunConfig

    return RunConfig(
        init="gt",
        data_root=str(YCBV),
        keyframes=str(keys),
        abstraction="learned",
        extra=tuple(sorted({"checkpoint": str(path), **extra}.items())),
    )


def _checkpoint_and_keys(tmp_path, objective: str):
    """A tiny descriptor checkpoint ``tmp_path/d/descriptor_net.pt`` of ``objective``, a one-keyframe list, and
    the checkpoint state (to export more objectives beside it)."""
    net = DescriptorNet(descriptor_dim=3, num_classes=22, depth=18, width=8)
    state = {"net_config": dict(net.config), "model": net.state_dict(), "step": 0, "extra": {}}
    path = export_weights({**state, "objective": objective}, tmp_path / "d" / "descriptor_net.pt")
    keys = tmp_path / "keys.txt"
    keys.write_text((YCBV / "image_sets" / "keyframe.txt").read_text().split()[0] + "\n")
    return path, keys, state


def test_segmentation_settings_are_part_of_the_run_hash(tmp_path):
    from bench.pipeline import build_pipeline
    from bench.runner.run import _run_info

    path, keys, state = _checkpoint_and_keys(tmp_path, "coords")
    hashes = set()
    plain = build_pipeline(_config(path, keys, mask_refinement="none"))
    assert "segmentation" not in plain.describe()  # the network's own argmax: the hash of earlier runs
    hashes.add(_run_info(plain.config, plain)["config_hash"])
    grabcut = build_pipeline(_config(path, keys, mask_refinement="grabcut"))
    described = grabcut.describe()["segmentation"]
    assert described["checkpoint"] is None and described["classes"] == "the initialization's"
    assert described["mask_refinement"]["method"] == "grabcut"
    hashes.add(_run_info(grabcut.config, grabcut)["config_hash"])
    export_weights({**state, "objective": "segmentation"}, tmp_path / "d" / "segmentation_net.pt")
    shipped = build_pipeline(_config(path, keys, mask_refinement="grabcut"))
    assert shipped.describe()["segmentation"]["checkpoint"].endswith("segmentation_net.pt")
    hashes.add(_run_info(shipped.config, shipped)["config_hash"])
    off = build_pipeline(_config(path, keys, mask_refinement="grabcut", segmentation_checkpoint="none"))
    assert off.describe()["segmentation"]["checkpoint"] is None
    assert len(hashes) == 3


def test_a_missing_segmentation_checkpoint_or_unknown_refinement_is_an_input_error(tmp_path):
    from bench.errors import InputError
    from bench.pipeline import build_pipeline

    path, keys, _ = _checkpoint_and_keys(tmp_path, "contrastive")
    with pytest.raises(InputError, match="segmentation checkpoint not found"):
        build_pipeline(_config(path, keys, segmentation_checkpoint=str(tmp_path / "nope.pt")))
    with pytest.raises(InputError, match="choose one of"):
        build_pipeline(_config(path, keys, mask_refinement="snake"))
