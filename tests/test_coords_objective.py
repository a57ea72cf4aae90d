"""The supervised ``coords`` objective: target rendering, one-frame fit, exact resume, objective in the run hash."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from bench.paths import ycbv_dir
from refiner.abstraction.coords import (
    COORD_LOW,
    coordinate_features,
    decode_coordinates,
    encode_coordinates,
    render_coordinate_target,
)
from refiner.abstraction.network import DescriptorNet
from refiner.abstraction.schedule import LRSchedule
from refiner.abstraction.training import (
    CoordinateTrainer,
    CoordSample,
    TrainConfig,
    checkpoint_objective,
    export_weights,
)

torch.set_num_threads(1)
YCBV = ycbv_dir()
MODELS = YCBV / "models"
needs_models = pytest.mark.skipif(not MODELS.is_dir(), reason="needs ../shared/ycbv/models")


def test_encode_decode_are_inverse_and_stay_off_background():
    class Box:
        vertices = np.array([[-0.1, -0.05, 0.0], [0.1, 0.05, 0.3]])

    pts = np.random.default_rng(0).uniform([-0.1, -0.05, 0.0], [0.1, 0.05, 0.3], (50, 3))
    f = encode_coordinates(pts, Box)
    assert f.min() >= COORD_LOW - 1e-6 and f.max() <= 1.0 + 1e-6
    assert np.allclose(decode_coordinates(f, Box), pts, atol=1e-6)
    assert np.allclose(coordinate_features(Box), [[COORD_LOW] * 3, [1.0] * 3])


@pytest.mark.slow
@pytest.mark.gl
@needs_models
def test_rendered_target_matches_the_gbuffer_at_gt():
    """The per-pixel target is the G-buffer's object-frame surface point, encoded; occluders stay background."""
    from bench.synth.stream import SceneStream
    from refiner.gbuffer import GBufferRenderer

    stream = SceneStream(1000, 160, 120, frames_per_scene=2, models_root=MODELS)
    frame = stream(1)
    coord_meshes = [m.with_features(coordinate_features(m)) for m in frame.meshes]
    renderer = GBufferRenderer(160, 120)
    target, valid = render_coordinate_target(renderer, coord_meshes, frame.T_cam_obj, frame.K, frame.inst)
    gbuf = renderer.render(coord_meshes, frame.T_cam_obj, frame.K)
    assert valid.sum() > 200 and not valid[frame.inst == 0].any()
    assert (target[~valid] == 0).all()
    for i, mesh in enumerate(frame.meshes):
        sel = valid & (gbuf.inst == i + 1)
        if sel.any():
            assert np.allclose(target[sel], encode_coordinates(gbuf.xyz_obj[sel], mesh), atol=2e-4)
            assert np.abs(decode_coordinates(target[sel], mesh) - gbuf.xyz_obj[sel]).max() < 1e-4  # metres


@pytest.mark.slow
@pytest.mark.gl
@needs_models
def test_stream_is_seeded_unbounded_and_shows_every_class():
    from bench.synth.dataset import YCBV_CLASSES
    from bench.synth.stream import SceneStream

    a = SceneStream(1000, 64, 48, frames_per_scene=1, models_root=MODELS)
    b = SceneStream(1000, 64, 48, frames_per_scene=1, models_root=MODELS)
    assert np.array_equal(a(5).rgb, b(5).rgb) and not np.array_equal(a(5).rgb, a(6).rgb)
    seen = set()
    for s in range(len(YCBV_CLASSES)):
        seen |= set(a.scene(s).layout.class_ids.tolist())
    assert seen == set(range(1, len(YCBV_CLASSES) + 1))


def _one_frame():
    """A GL-free frame: two textured rectangles with a smooth 3-channel target."""
    rng = np.random.default_rng(3)
    h, w = 48, 64
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    label = np.zeros((h, w), np.int64)
    target = np.zeros((h, w, 3), np.float32)
    ys, xs = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    for cid, (y0, x0) in ((1, (8, 6)), (2, (24, 36))):
        rgb[y0 : y0 + 16, x0 : x0 + 20] = rng.integers(0, 256, (16, 20, 3), dtype=np.uint8)
        label[y0 : y0 + 16, x0 : x0 + 20] = cid
        sl = (slice(y0, y0 + 16), slice(x0, x0 + 20))
        target[sl] = np.stack([0.2 + 0.8 * xs[sl], 0.2 + 0.8 * ys[sl], np.full(xs[sl].shape, 0.3 * cid)], -1)
    return CoordSample(rgb, label, target, label > 0)


def _coord_trainer(source, schedule=None, lr=3e-3):
    torch.manual_seed(0)
    net = DescriptorNet(descriptor_dim=3, num_classes=3, depth=18, width=8)
    return CoordinateTrainer(net, source, TrainConfig(lr=lr, weight_decay=0.0, pairs_per_step=1, schedule=schedule))


@pytest.mark.slow
def test_training_on_one_frame_drives_its_dense_error_near_zero():
    sample = _one_frame()
    tr = _coord_trainer(lambda i: sample, LRSchedule("cosine", lr=3e-3, steps=250, warmup_steps=10))

    def dense_error():
        tr.net.eval()
        with torch.no_grad():
            x, target, valid, _ = tr.batch([sample])
            desc, _ = tr.net(x)
        return float((desc - target).abs().permute(0, 2, 3, 1)[valid].median())

    before = dense_error()
    for _ in range(250):
        tr.step()
    after = dense_error()
    assert after < 0.02 and after < before / 10, (before, after)  # features span 0.2-1.0


@pytest.mark.slow
def test_resumed_training_equals_an_uninterrupted_one(tmp_path):
    """Weights, Adam state, step and schedule (warm-up + cosine) come back: 2 + 2 steps == 4 steps."""

    def source(i):
        s = _one_frame()
        rng = np.random.default_rng(i)  # a different image per index, as the stream gives
        s.rgb = np.clip(s.rgb.astype(int) + rng.integers(-30, 30, s.rgb.shape), 0, 255).astype(np.uint8)
        return s

    sched = LRSchedule("cosine", lr=1e-3, steps=4, warmup_steps=1)
    full = _coord_trainer(source, sched)
    for _ in range(4):
        full.step()
    part = _coord_trainer(source, sched)
    part.step(), part.step()
    ckpt = part.save(tmp_path / "last.pt")
    torch.manual_seed(99)
    resumed = _coord_trainer(source, sched)
    resumed.load(ckpt)
    resumed.step(), resumed.step()
    assert [h["lr"] for h in resumed.history] == [h["lr"] for h in full.history]
    for (k, a), b in zip(full.net.state_dict().items(), resumed.net.state_dict().values()):
        assert torch.allclose(a.float(), b.float(), atol=1e-6, rtol=0), k
    other = _coord_trainer(source, LRSchedule("cosine", lr=1e-3, steps=8, warmup_steps=1))
    with pytest.raises(ValueError, match="schedule"):
        other.load(ckpt)
    wider = _coord_trainer(source, sched)
    wider.config.pairs_per_step = 2
    with pytest.raises(ValueError, match="--batch"):
        wider.load(ckpt)


@pytest.mark.slow
@pytest.mark.gl
@needs_models
def test_cli_stream_worker_gives_the_same_training(tmp_path):
    """The stream rendered by the worker process trains exactly as the in-process stream; the objective is saved."""
    from bench.cli import main as bench_main

    outs = []
    for workers in ("0", "1"):
        out = tmp_path / f"w{workers}"
        assert (
            bench_main(
                [
                    "train-descriptors",
                    "--objective",
                    "coords",
                    "--out",
                    str(out),
                    "--steps",
                    "2",
                    "--batch",
                    "2",
                    "--width",
                    "8",
                    "--depth",
                    "18",
                    "--resolution",
                    "64x48",
                    "--frames-per-scene",
                    "2",
                    "--threads",
                    "1",
                    "--no-progress",
                    "--data-workers",
                    workers,
                ]
            )
            == 0
        )
        outs.append(torch.load(out / "descriptor_net.pt", weights_only=True))
        record = json.loads((out / "training.json").read_text())
        assert record["objective"] == "coords" and record["status"] == "finished" and record["samples_seen"] == 4
    for k, v in outs[0]["model"].items():
        assert torch.equal(v, outs[1]["model"][k]), k
    assert checkpoint_objective(tmp_path / "w1" / "descriptor_net.pt") == "coords"


@pytest.mark.gl
@pytest.mark.skipif(not YCBV.is_dir(), reason="needs ../shared/ycbv")
def test_objective_is_part_of_the_run_hash_and_picks_the_mesh_features(tmp_path):
    from bench.pipeline import build_pipeline
    from bench.runner import RunConfig
    from bench.runner.run import _run_info

    net = DescriptorNet(descriptor_dim=3, num_classes=22, depth=18, width=8)
    state = {"net_config": dict(net.config), "model": net.state_dict(), "step": 0, "extra": {}}
    keys = tmp_path / "keys.txt"
    keys.write_text((YCBV / "image_sets" / "keyframe.txt").read_text().split()[0] + "\n")
    hashes = {}
    for objective in ("contrastive", "coords"):
        path = export_weights({**state, "objective": objective}, tmp_path / objective / "descriptor_net.pt")
        cfg = RunConfig(
            init="gt",
            data_root=str(YCBV),
            keyframes=str(keys),
            abstraction="learned",
            extra=(("checkpoint", str(path)),),
        )
        pipeline = build_pipeline(cfg)
        assert pipeline.describe()["objective"] == objective
        hashes[objective] = _run_info(cfg, pipeline)["config_hash"]
        if objective == "coords":
            cid = pipeline.dataset.frame(0).objects[0].class_id
            mesh = pipeline.mesh(cid)
            assert np.array_equal(mesh.features, coordinate_features(mesh))
    assert hashes["contrastive"] != hashes["coords"]


@pytest.mark.slow
def test_a_constant_lr_may_continue_a_cosine_checkpoint(tmp_path):
    sample = _one_frame()
    tr = _coord_trainer(lambda i: sample, LRSchedule("cosine", lr=1e-3, steps=4, warmup_steps=1))
    tr.step()
    ckpt = tr.save(tmp_path / "last.pt")
    drop = _coord_trainer(lambda i: sample, LRSchedule("constant", lr=1e-5, steps=4, warmup_steps=0))
    drop.load(ckpt)
    assert drop.step()["lr"] == 1e-5 and drop.step_count == 2


@pytest.mark.skipif(not YCBV.is_dir(), reason="needs ../shared/ycbv")
def test_fuse_refuses_a_coords_checkpoint(tmp_path, capsys):
    from bench.cli import main as bench_main

    net = DescriptorNet(descriptor_dim=3, num_classes=22, depth=18, width=8)
    path = export_weights(
        {"net_config": dict(net.config), "model": net.state_dict(), "step": 0, "extra": {}, "objective": "coords"},
        tmp_path / "descriptor_net.pt",
    )
    assert bench_main(["fuse", "--checkpoint", str(path), "--data-root", str(YCBV), "--views", "1"]) == 2
    assert "needs no fusion" in capsys.readouterr().err


def test_mask_iou_and_boundary_error_on_known_masks():
    from refiner.abstraction.quality import boundary_error_px, mask_iou

    gt = np.zeros((60, 80), bool)
    gt[10:40, 20:50] = True
    assert mask_iou(gt, gt) == 1.0 and boundary_error_px(gt, gt) == 0.0
    grown = np.zeros_like(gt)
    grown[7:43, 17:53] = True  # 3 px wider on every side
    assert boundary_error_px(grown, gt) == pytest.approx(3.0, abs=0.3)
    assert mask_iou(grown, gt) == pytest.approx(900 / 1296)
    assert np.isnan(boundary_error_px(np.zeros_like(gt), gt))
