"""bench.scoring: the one scoring stage (pose errors) and the one builder of a run's init/refined AUC tables."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import metrics
from bench.scoring import auc_tables, model_tree, score_instances


class Models:
    """A dataset stand-in: two point models (metres) under a root."""

    def __init__(self, root="models-a"):
        rng = np.random.default_rng(0)
        self.root = root
        self.points = {1: rng.normal(size=(200, 3)) * 0.05, 2: rng.normal(size=(150, 3)) * 0.03}

    def model_points(self, class_id):
        return self.points[class_id]


def _shifted(dx):
    T = np.eye(4)
    T[0, 3] = dx
    return T


def test_score_instances_errors_and_misses():
    ds = Models()
    T_gt = np.stack([np.eye(4)] * 3)
    T_est = np.stack([_shifted(0.01), np.eye(4), np.full((4, 4), np.nan)])
    out = score_instances(ds, [1, 2, 1], T_est, T_gt)
    assert set(out) == {"add", "adds", "rot_err_deg", "trans_err_m"}
    assert out["add"][0] == pytest.approx(0.01) and out["trans_err_m"][0] == pytest.approx(0.01)
    assert out["rot_err_deg"][0] == pytest.approx(0.0, abs=1e-6)
    assert out["add"][1] == 0.0 and out["adds"][1] == 0.0
    assert all(np.isinf(out[k][2]) for k in out)  # a miss: inf everywhere
    assert 0 < out["adds"][0] <= out["add"][0]


def test_score_instances_matches_metrics_and_barely_depends_on_batching():
    ds = Models()
    rng = np.random.default_rng(1)
    T_est = np.stack([np.eye(4)] * 5)
    T_est[:, :3, 3] = rng.normal(size=(5, 3)) * 0.02
    T_gt = np.stack([np.eye(4)] * 5)
    cls = np.array([1, 2, 2, 1, 2])
    batch = score_instances(ds, cls, T_est, T_gt)
    for i in range(5):
        one = score_instances(ds, cls[i : i + 1], T_est[i : i + 1], T_gt[i : i + 1])
        for k in batch:
            assert one[k][0] == pytest.approx(batch[k][i], rel=1e-12)  # ADD-S sums in another order
    pts = ds.model_points(2)
    assert batch["add"][1] == metrics.add(pts, T_est[1, :3, :3], T_est[1, :3, 3], T_gt[1, :3, :3], T_gt[1, :3, 3])


def test_threaded_scoring_with_grids_equals_one_thread_bit_for_bit(tmp_path, monkeypatch):
    # Grids on (threshold 1 query point): the kernel-loading task runs beside the ADD tasks.
    import metrics.pose_error as pe
    from bench.scoring import start_scoring

    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path))
    monkeypatch.setattr(pe, "GRID_MIN_QUERIES", 1)
    rng = np.random.default_rng(2)
    cls = rng.integers(1, 3, size=40)
    T_gt = np.stack([np.eye(4)] * 40)
    T_est = T_gt.copy()
    T_est[:, :3, 3] = rng.normal(size=(40, 3)) * 0.05
    T_est[3] = np.nan  # a miss
    monkeypatch.setenv("ARC6D_EVAL_THREADS", "1")
    one = score_instances(Models("models-t1"), cls, T_est, T_gt)
    monkeypatch.setenv("ARC6D_EVAL_THREADS", "2")
    wait = start_scoring(Models("models-t2"), cls, T_est, T_gt)
    two = wait()
    assert all(one[k].tobytes() == two[k].tobytes() for k in one) and np.isinf(two["adds"][3])
    assert wait() is two  # waiting again returns the same result


def test_an_error_in_a_scoring_thread_reaches_wait(monkeypatch):
    from bench.scoring import start_scoring

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setenv("ARC6D_EVAL_THREADS", "2")
    monkeypatch.setattr(metrics, "adds", broken)
    wait = start_scoring(Models("models-e"), [1, 2], np.stack([np.eye(4)] * 2), np.stack([np.eye(4)] * 2))
    with pytest.raises(RuntimeError, match="boom"):
        wait()


def test_model_tree_is_cached_per_root_and_rebuilt_when_points_change():
    ds = Models("models-b")
    assert model_tree(ds, 1) is model_tree(ds, 1)
    old = model_tree(ds, 1)
    ds.points[1] = ds.points[1] * 2.0
    assert model_tree(ds, 1) is not old and np.array_equal(model_tree(ds, 1).data, ds.points[1])


def test_grid_tree_is_written_to_the_cache_and_read_back_bit_for_bit(tmp_path, monkeypatch):
    import bench.scoring as scoring
    from metrics.pose_error import ModelTree

    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path))
    ds = Models("models-grid")
    built = model_tree(ds, 1, grid=True)
    assert built.has_grid and len(list((tmp_path / "trees").glob("*.npz"))) == 1
    with np.load(next((tmp_path / "trees").glob("*.npz"))) as z:  # candidate rows as point indices
        assert "grid_cand_index" in z.files and "grid_cand" not in z.files
    scoring._MODEL_TREES.clear()
    read = model_tree(ds, 1, grid=True)  # from the file this time
    assert read is not built and read.has_grid
    query = np.random.default_rng(2).normal(size=(5000, 3)) * 0.06
    plain = ModelTree(ds.model_points(1))
    expected = plain.nearest_distance(query)  # KD-tree path
    assert read.nearest_distance(query).tobytes() == expected.tobytes()
    assert np.array_equal(read.query_order, plain.query_order)
    for path in (tmp_path / "trees").glob("*.npz"):
        path.write_bytes(b"damaged")  # an unreadable cache is rebuilt, never trusted
    scoring._MODEL_TREES.clear()
    assert model_tree(ds, 1, grid=True).nearest_distance(query).tobytes() == expected.tobytes()


def test_auc_tables_init_and_refined_leave_out_unreadable_frames():
    names = ["a", "b"]
    inst = pd.DataFrame(
        {
            "class_id": [1, 2, 0],
            "add_init": [0.05, 0.2, np.inf],
            "adds_init": [0.01, 0.2, np.inf],
            "add_refined": [0.0, 0.0, np.inf],
            "adds_refined": [0.0, 0.0, np.inf],
        }
    )
    init, refined = auc_tables(inst, names)
    assert init["object"].tolist() == ["a", "b", "ALL", "MEAN"]
    assert refined.set_index("object").loc["ALL", "ADD"] == pytest.approx(100.0)
    assert init.set_index("object").loc["b", "ADD"] == 0.0  # 0.2 m is beyond the 0.1 m curve
    forced, _ = auc_tables(inst, names + ["c"], classes=[1, 2, 3])
    assert np.isnan(forced.set_index("object").loc["c", "ADD"])
