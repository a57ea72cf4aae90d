"""bench.abstractions: one class per RunConfig.abstraction, the factory, and what each contributes."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from bench.abstractions import LearnedFeatures, NoAbstraction, OracleFeatures, TextureFeatures, make_abstraction
from bench.errors import InputError
from bench.paths import ycbv_dir
from bench.runner import RunConfig
from refiner.abstraction.coords import coordinate_features
from refiner.abstraction.network import DescriptorNet
from refiner.abstraction.training import export_weights
from refiner.mesh import Mesh

YCBV = ycbv_dir()
CLASSES = SimpleNamespace(class_names=["002_master_chef_can", "003_cracker_box"])


def _checkpoint(tmp_path, objective: str) -> Path:
    net = DescriptorNet(descriptor_dim=3, num_classes=22, depth=18, width=8)
    state = {"net_config": dict(net.config), "model": net.state_dict(), "step": 0, "extra": {}, "objective": objective}
    return export_weights(state, tmp_path / objective / "descriptor_net.pt")


def _config(abstraction: str, **extra) -> RunConfig:
    return RunConfig(init="gt", data_root=".", abstraction=abstraction, extra=tuple(sorted(extra.items())))


def _tetrahedron() -> Mesh:
    v = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.2, 0], [0, 0, 0.3]], np.float32)
    return Mesh("t", v, np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]], np.int32))


def test_the_factory_picks_the_class_the_config_names(tmp_path):
    assert type(make_abstraction(_config("none"), CLASSES)) is NoAbstraction
    assert type(make_abstraction(_config("oracle"), CLASSES)) is OracleFeatures
    ckpt = _checkpoint(tmp_path, "coords")
    learned = make_abstraction(_config("learned", checkpoint=str(ckpt), mask_refinement="grabcut"), CLASSES)
    assert type(learned) is LearnedFeatures
    assert learned.checkpoint == ckpt and learned.mask_refinement == "grabcut"
    assert learned.segmentation_checkpoint is None and learned.objective == "coords"
    for a in (make_abstraction(_config(n), CLASSES) for n in ("none", "oracle")):
        assert a.name == a.__class__.name and a.device == "cpu"


def test_the_factory_rejects_missing_checkpoints_and_unknown_refinements(tmp_path):
    with pytest.raises(InputError, match="learned-abstraction checkpoint not found"):
        make_abstraction(_config("learned", checkpoint=str(tmp_path / "missing.pt")), CLASSES)
    ckpt = str(_checkpoint(tmp_path, "coords"))
    with pytest.raises(InputError, match="segmentation checkpoint not found"):
        make_abstraction(_config("learned", checkpoint=ckpt, segmentation_checkpoint=str(tmp_path / "s.pt")), CLASSES)
    with pytest.raises(InputError, match="choose one of"):
        make_abstraction(_config("learned", checkpoint=ckpt, mask_refinement="snake"), CLASSES)


def test_describe_entries(tmp_path):
    from data_manifests import file_sha256

    assert NoAbstraction().describe() == {} and OracleFeatures().describe() == {}
    ckpt = _checkpoint(tmp_path, "contrastive")
    plain = LearnedFeatures(ckpt, CLASSES.class_names)
    assert plain.describe() == {
        "checkpoint": str(ckpt),
        "checkpoint_sha256": file_sha256(ckpt),
        "objective": "contrastive",
    }
    seg = LearnedFeatures(ckpt, CLASSES.class_names, mask_refinement="grabcut").describe()["segmentation"]
    assert seg["checkpoint"] is None and seg["classes"] == "the initialization's"
    assert seg["mask_refinement"]["method"] == "grabcut"


def test_kinds_refine_and_carry_features():
    assert (NoAbstraction.refines, NoAbstraction.has_features) == (False, False)
    assert OracleFeatures.refines and OracleFeatures.has_features
    assert LearnedFeatures.refines and LearnedFeatures.has_features


def test_annotate_follows_the_kind_and_the_objective(tmp_path):
    from refiner.abstraction import save_fused

    mesh = _tetrahedron()
    assert NoAbstraction().annotate(1, mesh) is mesh
    assert np.array_equal(OracleFeatures().annotate(1, mesh).features, coordinate_features(mesh))
    coords = LearnedFeatures(_checkpoint(tmp_path, "coords"), CLASSES.class_names)
    assert np.array_equal(coords.annotate(1, mesh).features, coordinate_features(mesh))
    ckpt = _checkpoint(tmp_path, "contrastive")
    fused = np.arange(8, dtype=np.float32).reshape(4, 2)
    save_fused(ckpt.parent / "fused", "003_cracker_box", fused, "sha")
    assert np.array_equal(LearnedFeatures(ckpt, CLASSES.class_names).annotate(2, mesh).features, fused)


def test_none_observes_no_channels_and_no_label():
    A, label = NoAbstraction().observe(None, 8, 6, renderer_for=None, mesh_of=None)
    assert A.shape == (0, 6, 8) and A.dtype == torch.float32 and label is None


def test_learned_check_inputs_needs_fused_features_for_contrastive(tmp_path):
    learned = LearnedFeatures(_checkpoint(tmp_path, "contrastive"), CLASSES.class_names)
    with pytest.raises(InputError, match="no fused features"):
        learned.check_inputs([])  # an empty dataset: only the checkpoint is checked
    LearnedFeatures(_checkpoint(tmp_path, "coords"), CLASSES.class_names).check_inputs([])  # nothing needed


def test_learned_check_inputs_needs_colour_images(tmp_path):
    class NoImages(list):
        def frame(self, i):
            return SimpleNamespace(
                has_images=lambda: False, has_color=lambda: False, color_path=tmp_path / "000001-color.png"
            )

    data = NoImages([0])
    with pytest.raises(InputError, match="needs the colour images"):
        LearnedFeatures(_checkpoint(tmp_path, "coords"), CLASSES.class_names).check_inputs(data)


@pytest.mark.gl
@pytest.mark.skipif(not (YCBV / "models").is_dir(), reason="needs ../shared/ycbv")
def test_oracle_observes_the_features_rendered_at_gt(tmp_path):
    """The pipeline's observation under ``oracle`` is the annotated meshes rendered at the GT poses, with the
    class id of each pixel's object as its label."""
    from bench.pipeline import build_pipeline

    keys = tmp_path / "keys.txt"
    keys.write_text((YCBV / "image_sets" / "keyframe.txt").read_text().split()[0] + "\n")
    p = build_pipeline(RunConfig(init="gt", data_root=str(YCBV), keyframes=str(keys), abstraction="oracle"))
    assert isinstance(p.abstraction, OracleFeatures)
    frame = p.dataset.frame(0)
    w, h = p.image_size(frame)
    A, label = p.observe(frame, w, h)
    cids = [o.class_id for o in frame.objects]
    gbuf = p.renderer(w, h).render([p.mesh(c) for c in cids], np.stack([o.T_cam_obj for o in frame.objects]), frame.K)
    assert np.array_equal(A.permute(1, 2, 0).numpy(), gbuf.feat)
    assert np.array_equal(label.numpy(), np.array([0] + cids)[gbuf.inst])
    assert set(np.unique(label.numpy())) <= {0, *cids} and (label.numpy() > 0).any()
    with pytest.raises(ValueError, match="needs the learned abstraction"):
        p.predict(frame)


def test_each_abstraction_has_one_name():
    """The class of each run abstraction is named after its ``--abstraction`` value; the old oracle name stays as
    a deprecated alias of the same class."""
    from bench import abstractions
    from bench.runner.config import ABSTRACTIONS

    classes = {cls.name: cls for cls in (NoAbstraction, OracleFeatures, LearnedFeatures, TextureFeatures)}
    assert tuple(sorted(classes)) == tuple(sorted(ABSTRACTIONS))
    assert all(cls.__name__.lower().startswith(name) for name, cls in classes.items() if name != "none")
    assert abstractions.GroundTruthFeatures is OracleFeatures
