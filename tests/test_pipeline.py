"""bench.pipeline on the real shared YCB-Video ground truth (no images needed: none / oracle abstractions); the
learned abstraction on CUDA against the CPU on synth-mini (it has images)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bench.errors import InputError
from bench.paths import ycbv_dir
from bench.pipeline import build_pipeline
from bench.runner import RunConfig

torch.set_num_threads(1)
YCBV = ycbv_dir()
pytestmark = pytest.mark.gl


def config(abstraction: str, tmp_path, **kw) -> RunConfig:
    keys = tmp_path / "keys.txt"
    keys.write_text((YCBV / "image_sets" / "keyframe.txt").read_text().split()[0] + "\n")
    return RunConfig(
        init="perturbed:8,0.015,3", data_root=str(YCBV), keyframes=str(keys), abstraction=abstraction, **kw
    )


@pytest.mark.shared
def test_none_is_no_refinement(tmp_path):
    p = build_pipeline(config("none", tmp_path))
    frame = p.dataset.frame(0)
    est = p.init.estimates(frame)
    est[frame.objects[0].class_id] = None  # one miss
    res = p.refine_frame(frame, est)
    assert [r.class_id for r in res] == [o.class_id for o in frame.objects]
    assert res[0].status == "miss" and res[0].T_refined is None
    for r in res[1:]:
        assert r.status == "ok" and r.iterations == 0 and np.array_equal(r.T_refined, est[r.class_id])
    assert p.describe()["refines"] is False


@pytest.mark.shared
@pytest.mark.slow
def test_oracle_refinement_reduces_error_and_silhouettes(tmp_path):
    p = build_pipeline(config("oracle", tmp_path, iterations=15))
    frame = p.dataset.frame(0)
    est = p.init.estimates(frame)
    res = {r.class_id: r for r in p.refine_frame(frame, est)}
    err0 = [np.linalg.norm(est[o.class_id][:3, 3] - o.T_cam_obj[:3, 3]) for o in frame.objects]
    err1 = [np.linalg.norm(res[o.class_id].T_refined[:3, 3] - o.T_cam_obj[:3, 3]) for o in frame.objects]
    assert np.mean(err1) < np.mean(err0)  # wiring check; LightDR's own tests judge convergence
    assert all(r.iterations == 15 and r.status == "ok" for r in res.values())
    obj = frame.objects[1]
    mask = p.silhouette(frame, obj.class_id, obj.T_cam_obj)
    assert mask.shape == (480, 640) and mask.dtype == bool and 100 < mask.sum() < mask.size // 2
    far = obj.T_cam_obj.copy()
    far[0, 3] += 5.0  # moved out of view
    assert not p.silhouette(frame, obj.class_id, far).any()


@pytest.mark.shared
def test_render_detail_reaches_the_refinement(tmp_path):
    """``render_detail``: ``lod`` refines coarse-to-fine with decimated meshes, ``full`` at full resolution with
    the full meshes (the paper's); the preset's own settings stay."""
    for detail, schedule, faces in (("lod", (4, 2, 1), 2048), ("full", (), 0)):
        p = build_pipeline(config("oracle", tmp_path, refine_preset="paper-lod", render_detail=detail))
        frame = p.dataset.frame(0)
        est = p.init.estimates(frame)
        args, _ = p.refine_inputs(frame, [o.class_id for o in frame.objects], est)
        cfg = args[5]
        assert (cfg.coarse_to_fine, cfg.lod_faces, cfg.loss_pyramid) == (schedule, faces, 1)
        assert p.describe()["render_detail"] == detail
    p = build_pipeline(config("oracle", tmp_path, refine_preset="paper", render_detail="lod"))  # paper: always full
    frame = p.dataset.frame(0)
    args, _ = p.refine_inputs(frame, [o.class_id for o in frame.objects], p.init.estimates(frame))
    assert (args[5].coarse_to_fine, args[5].lod_faces, args[5].adagrad_state) == ((), 0, "parameter")


@pytest.mark.shared
def test_learned_needs_a_checkpoint(tmp_path):
    cfg = config("learned", tmp_path, extra=(("checkpoint", str(tmp_path / "missing.pt")),))
    with pytest.raises(InputError, match="checkpoint"):
        build_pipeline(cfg)


@pytest.mark.shared
@pytest.mark.slow
def test_oracle_refinement_is_deterministic(tmp_path):
    poses = []
    for _ in range(2):
        p = build_pipeline(config("oracle", tmp_path, iterations=5))
        frame = p.dataset.frame(0)
        poses.append(np.stack([r.T_refined for r in p.refine_frame(frame, p.init.estimates(frame))]))
    assert np.array_equal(poses[0], poses[1])


def test_learned_run_on_data_without_images_fails_up_front(ycbv_root, tmp_path, capsys):
    """The public YCB-Video keyframes have GT but no images: `bench run` with the learned abstraction stops
    with one clear line (exit 2) before writing any shard, instead of recording every frame as an error."""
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
            "learned",
            "--out",
            str(tmp_path / "run"),
            "--workers",
            "1",
            "--no-progress",
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err
    assert "-color.png" in err and "bench eval" in err
    assert not (tmp_path / "run" / "shards").exists() or not any((tmp_path / "run" / "shards").iterdir())


@pytest.mark.cuda
def test_oracle_refinement_on_cuda_matches_cpu(tmp_path):
    """``--device cuda`` end to end on one keyframe: the same poses as on the CPU, to float tolerance."""
    cpu = build_pipeline(config("oracle", tmp_path, iterations=5))
    gpu = build_pipeline(config("oracle", tmp_path, iterations=5, device="cuda"))
    frame = cpu.dataset.frame(0)
    est = cpu.init.estimates(frame)
    for a, b in zip(cpu.refine_frame(frame, est), gpu.refine_frame(frame, est)):
        assert a.status == b.status == "ok"
        np.testing.assert_allclose(b.T_refined, a.T_refined, atol=1e-4)


@pytest.mark.cuda
def test_learned_refinement_on_cuda_agrees_with_cpu(tmp_path):
    """The default method (shipped learned abstraction, GrabCut masks, preset ``rgb``) with ``--device cuda`` on
    one synth-mini frame: every object refined on both devices, the poses within 5 mm / 2 degrees of the CPU's
    (the networks' float sums differ on the GPU, so GrabCut may move a few mask pixels)."""
    from bench.synth import ensure_default_dataset
    from refiner.geometry import rotation_angle_rad

    root = ensure_default_dataset()
    keys = tmp_path / "keys.txt"
    keys.write_text((root / "image_sets" / "keyframe.txt").read_text().split()[0] + "\n")
    runs = []
    for device in ("cpu", "cuda"):
        p = build_pipeline(
            RunConfig(
                init="posecnn",
                data_root=str(root),
                keyframes=str(keys),
                abstraction="learned",
                iterations=10,
                device=device,
            )
        )
        frame = p.dataset.frame(0)
        est = p.init.estimates(frame)
        runs.append({r.class_id: r for r in p.refine_frame(frame, est)})
    cpu, gpu = runs
    assert set(cpu) == set(gpu) and len(cpu) >= 3
    for cid, a in cpu.items():
        b = gpu[cid]
        assert a.status == b.status
        if a.status == "ok":
            assert np.linalg.norm(b.T_refined[:3, 3] - a.T_refined[:3, 3]) < 5e-3
            assert np.degrees(rotation_angle_rad(b.T_refined[:3, :3], a.T_refined[:3, :3])) < 2.0
