"""Basin bins, labels, per-bin AUC and the silhouette overlap."""

from __future__ import annotations

import numpy as np
import pytest

from metrics import basin_table, mask_overlap_pct
from metrics.basin import bin_edges_overlap_pct, bin_edges_rotation_deg, bin_labels

INF = np.inf


def test_edges_and_labels():
    np.testing.assert_allclose(bin_edges_rotation_deg(), np.arange(0, 50, 5))
    np.testing.assert_allclose(bin_edges_overlap_pct(25), [0, 25, 50, 75, 100])
    assert bin_labels(bin_edges_rotation_deg(15, 45)) == ["(0-15]", "(15-30]", "(30-45]"]
    assert bin_labels([0, 2.5, 5]) == ["(0-2.5]", "(2.5-5]"]
    with pytest.raises(ValueError, match="multiple"):
        bin_edges_rotation_deg(7, 45)


def test_bins_are_right_closed_and_auc_per_bin():
    edges = [0, 5, 10, 15]
    values = [5.0, 0.0, 7.5, 10.0, 3.0, 99.0, np.nan]
    add = [0.05, 0.04, INF, 0.02, 0.03, 0.01, 0.01]
    adds = [0.05, 0.04, 0.05, 0.02, INF, 0.01, 0.01]
    t = basin_table(values, add, adds, edges)
    assert list(t.columns) == ["bin", "count", "ADD", "ADD-S"]
    assert t["bin"].tolist() == ["(0-5]", "(5-10]", "(10-15]"]
    # (0-5] holds 5.0, 0.0 (first edge included), 3.0; (5-10] holds 7.5, 10.0; 99 and NaN are out.
    assert t["count"].tolist() == [3, 2, 0]
    # [.05, .04, .03]: (.03/3 + .01*2/3 + .01 + .05) / .1
    assert t.loc[0, "ADD"] == pytest.approx(100 * (0.01 + 0.02 / 3 + 0.06) / 0.1)
    # [.05, .04, inf]: (.04/3 + .01*2/3 + .05*2/3) / .1
    assert t.loc[0, "ADD-S"] == pytest.approx(100 * (0.04 / 3 + 0.06 * 2 / 3) / 0.1)
    assert t.loc[1, "ADD"] == pytest.approx(50.0)  # [inf, .02]
    assert t.loc[1, "ADD-S"] == pytest.approx(90.0)  # [.05, .02]: (.02*.5 + .03 + .05) / .1
    assert np.isnan(t.loc[2, "ADD"]) and np.isnan(t.loc[2, "ADD-S"])


def test_basin_rejects_bad_input():
    with pytest.raises(ValueError, match="length"):
        basin_table([1.0, 2.0], [0.0], [0.0, 0.0], [0, 5])
    with pytest.raises(ValueError, match="increasing"):
        basin_table([1.0], [0.0], [0.0], [5, 0])


def test_mask_overlap_is_iou_percent():
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[:2, :2] = True  # 4 pixels
    b[:2, 1:3] = True  # 4 pixels, 2 shared -> IoU 2/6
    assert mask_overlap_pct(a, b) == pytest.approx(100 / 3)
    assert mask_overlap_pct(a, a) == 100.0
    batch = mask_overlap_pct(np.stack([a, a, np.zeros_like(a)]), np.stack([b, ~a, np.zeros_like(a)]))
    assert batch.shape == (3,)
    assert batch[0] == pytest.approx(100 / 3) and batch[1] == 0.0 and np.isnan(batch[2])
    with pytest.raises(ValueError, match="shape"):
        mask_overlap_pct(a, b[:3])
