"""The acceptance check (bench.accept): scores, the per-object decision, the pipeline keeping the init where the
refinement disagrees with the depth image, its instances.parquet columns and --no-accept-check."""

from __future__ import annotations

import argparse
from types import SimpleNamespace

import numpy as np
import pytest

from bench import accept
from bench.runner import RunConfig, add_run_arguments, config_from_args
from bench.runner.config import config_hash


def test_depth_scores_truncate_and_need_pixels():
    inst = np.zeros((10, 10), np.int32)
    inst[:5] = 1  # object 0: 50 px; object 1: none
    depth_R = np.full((10, 10), 1.0, np.float32)
    depth_O = np.full((10, 10), 1.005, np.float32)
    depth_O[0] = 2.0  # 10 px far off: truncated at tau
    depth_O[1, :5] = 0  # no reading: not scored
    s = accept.depth_scores(inst, depth_R, depth_O, 2, tau=0.02, min_pixels=20)
    assert s[0] == pytest.approx((10 * 1.0 + 35 * 0.25) / 45, rel=1e-5)
    assert np.isnan(s[1])


def test_mask_scores_are_one_minus_iou():
    inst = np.zeros((10, 10), np.int32)
    obs = np.zeros((10, 10), np.int32)
    inst[:, :6] = 1
    obs[:, 3:] = 1  # overlap 30 of union 100
    assert accept.mask_scores(inst, obs, 1)[0] == pytest.approx(0.7)
    assert np.isnan(accept.mask_scores(inst, np.zeros_like(obs), 2, min_pixels=200)).all()


def test_decide_sums_depth_or_mask_and_edge():
    nan = np.nan
    init = accept.Scores(
        depth=np.array([0.2, 0.2, nan, nan, nan, 0.5]),
        mask=np.array([0.9, 0.9, 0.3, nan, nan, nan]),
        edge=np.array([-0.5, -0.5, -0.5, -0.5, nan, -0.2]),
    )
    ref = accept.Scores(
        depth=np.array([0.5, 0.1, nan, nan, nan, nan]),
        mask=np.array([0.1, 0.1, 0.6, nan, nan, nan]),
        edge=np.array([-0.9, -0.5, -0.5, -0.4, nan, nan]),
    )
    a = accept.decide(init, ref)
    # 0: depth worse by 0.3 but the outline on edges stronger by 0.4: kept; 1: depth better; 2: mask worse;
    # 3: edge only, weaker; 4: no evidence for either pose, kept; 5: the refined pose left the image: lost
    assert a.accepted.tolist() == [True, True, False, False, True, False]
    assert a.basis == ["depth+edge", "depth+edge", "mask+edge", "edge", "none", "lost"]
    assert a.score_init[0] == pytest.approx(-0.3) and a.score_refined[2] == pytest.approx(0.1)
    assert np.isnan(a.score_init[4]) and np.isnan(a.score_refined[5])


def test_edge_score_prefers_the_outline_on_the_contour():
    rgb = np.zeros((40, 40, 3), np.uint8)
    rgb[10:30, 10:30] = 200  # a bright square
    edges = accept.edge_strength(rgb)
    on = np.zeros((40, 40), np.int32)
    on[10:30, 10:30] = 1
    off = np.roll(on, 5, axis=1)  # slid 5 px to the right
    assert accept.edge_score(on, edges) < accept.edge_score(off, edges) < 0
    assert np.isnan(accept.edge_score(np.zeros_like(on), edges))


def _args(*argv):
    p = argparse.ArgumentParser()
    add_run_arguments(p)
    return p.parse_args(["--init", "gt", *argv])


def test_no_accept_check_flag_is_part_of_the_config(tmp_path):
    on = config_from_args(_args("--data-root", str(tmp_path)))
    off = config_from_args(_args("--data-root", str(tmp_path), "--no-accept-check"))
    assert on.extra_value("accept_check") is None and off.extra_value("accept_check") is False
    assert config_hash(on) != config_hash(off)
    assert config_from_args(_args("--data-root", str(tmp_path), "--accept-check")).extra == on.extra


@pytest.mark.gl
def test_pipeline_keeps_the_init_where_depth_disagrees(tmp_path, monkeypatch):
    """A 'refinement' that pushes object 0 5 cm deeper and snaps object 1 onto its GT: with the check on, object
    0 keeps its init (depth basis, its refined score worse) and object 1 its refined pose; both scores are
    recorded; with --no-accept-check both keep the optimiser's poses."""
    import refiner.refine
    from bench.datasets import resolve_data_root
    from bench.pipeline import build_pipeline

    root = resolve_data_root(None)
    keys = tmp_path / "keys.txt"
    keys.write_text((root / "image_sets" / "keyframe.txt").read_text().split()[0] + "\n")
    common = dict(
        init="perturbed:5,0.01,3",
        data_root=str(root),
        keyframes=str(keys),
        abstraction="none",
        iterations=1,
        refine_preset="rgbd",
    )
    p = build_pipeline(RunConfig(**common))
    frame = p.dataset.frame(0)
    assert len(frame.objects) >= 2
    est = p.init.estimates(frame)
    gt = {o.class_id: o.T_cam_obj for o in frame.objects}

    def fake_refine(renderer, meshes, T_init, *a, **kw):
        T = np.array(T_init, dtype=np.float64)
        T[0, :3, 3] *= 1 + 0.05 / T[0, 2, 3]
        for i in range(1, len(T)):
            T[i] = gt[present[i]]
        return SimpleNamespace(poses=T, iterations=1)

    present = [o.class_id for o in frame.objects if est.get(o.class_id) is not None]
    monkeypatch.setattr(refiner.refine, "refine_scene", fake_refine)
    res = {r.class_id: r for r in p.refine_frame(frame, est)}
    first, second = res[present[0]], res[present[1]]
    assert first.accept_basis == "depth+edge" and not first.accepted
    assert first.accept_score_refined > first.accept_score_init
    np.testing.assert_array_equal(first.T_refined, first.T_init)
    assert not np.array_equal(first.T_optimised, first.T_init)
    assert second.accepted and second.accept_score_refined < second.accept_score_init
    np.testing.assert_array_equal(second.T_refined, gt[present[1]])
    assert p.describe()["accept_check"] is True

    off = build_pipeline(RunConfig(**common, extra=(("accept_check", False),)))
    res_off = {r.class_id: r for r in off.refine_frame(frame, est)}
    assert res_off[present[0]].accept_basis == "" and res_off[present[0]].accepted
    np.testing.assert_array_equal(res_off[present[0]].T_refined, first.T_optimised)
