"""VOCap AUC (YCB_Video_toolbox semantics) and the < 2 cm fraction on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from metrics import fraction_below, vocap_auc

INF = np.inf


def test_single_error_below_threshold_gives_one():
    assert vocap_auc([0.05]) == pytest.approx(1.0)


def test_one_hit_one_miss_by_hand():
    # mrec = [0, .02, .1], mpre = [0, .5, .5] -> (.02*.5 + .08*.5) / .1 = 0.5
    assert vocap_auc([0.02, INF]) == pytest.approx(0.5)


def test_two_hits_right_endpoint_sum_by_hand():
    # mrec = [0, .02, .06, .1], mpre = [0, .5, 1, 1] -> (.02*.5 + .04*1 + .04*1) / .1 = 0.9
    # (the exact area under the empirical CDF would be 0.7: the step sum is the toolbox's, on purpose)
    assert vocap_auc([0.06, 0.02]) == pytest.approx(0.9)


def test_all_misses_and_empty_give_zero():
    assert vocap_auc([INF, INF]) == 0.0
    assert vocap_auc([]) == 0.0
    assert vocap_auc([0.2, 0.5]) == 0.0


def test_errors_above_threshold_are_misses_that_stay_in_the_denominator():
    assert vocap_auc([0.02, 0.1000001]) == pytest.approx(vocap_auc([0.02, INF]))
    assert vocap_auc([0.02, 0.3]) == pytest.approx(0.5)


def test_error_exactly_at_threshold_is_kept():
    # mrec = [0, .02, .1, .1], mpre = [0, .5, 1, 1]: (.02*.5 + .08*1) / .1 = 0.9, not the miss value 0.5
    assert vocap_auc([0.02, 0.1]) == pytest.approx(0.9)


def test_nan_counts_as_miss():
    assert vocap_auc([0.02, np.nan]) == pytest.approx(0.5)


def test_ties_collapse_to_one_step():
    # mrec = [0, .04, .04, .1], mpre = [0, .5, 1, 1]: the step at .04 takes the FIRST tied accuracy (.5),
    # as the toolbox does -> (.04*.5 + .06*1) / .1 = 0.8
    assert vocap_auc([0.04, 0.04]) == pytest.approx(0.8)
    # with two misses: mpre = [0, .25, .5, .5] -> (.04*.25 + .06*.5) / .1 = 0.4
    assert vocap_auc([0.04, 0.04, INF, INF]) == pytest.approx(0.4)


def test_order_independence():
    d = np.random.default_rng(0).uniform(0, 0.15, size=50)
    d[::7] = INF
    assert vocap_auc(d) == pytest.approx(vocap_auc(d[::-1])) == pytest.approx(vocap_auc(np.sort(d)))


def test_step_sum_exceeds_exact_area_by_at_most_one_over_n():
    d = np.random.default_rng(1).uniform(0, 0.1, size=200)
    grid = np.linspace(0, 0.1, 200001)
    exact = np.trapezoid((d[None, :] <= grid[:, None]).mean(axis=1), grid) / 0.1
    assert exact <= vocap_auc(d) <= exact + 1 / len(d) + 1e-4


def test_other_max_threshold_scales():
    assert vocap_auc([0.5, INF], max_threshold=1.0) == pytest.approx(0.5)


def test_fraction_below_is_strict_and_counts_misses():
    assert fraction_below([0.01, 0.02, 0.019, INF]) == pytest.approx(0.5)
    assert fraction_below([np.nan, 0.001]) == pytest.approx(0.5)
    assert fraction_below([]) == 0.0
    assert fraction_below([0.04], threshold=0.05) == 1.0


def test_negative_distance_rejected():
    with pytest.raises(ValueError, match="non-negative"):
        vocap_auc([-0.01])
