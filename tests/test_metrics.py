"""Map metrics against brute-force definitions and published examples."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from radarmap import GridSpec, GroundTruth, OccupancyMap
from radarmap.mapio import resample_truth
from radarmap.metrics import (
    average_precision,
    brier_score,
    evaluate,
    expected_calibration_error,
    log_loss,
    metric_names,
    rates_at,
    roc_auc,
    uncertainty_correlation,
)


def brute_auc(scores, labels):
    pos, neg = scores[labels], scores[~labels]
    wins = sum(1.0 if p > n else 0.5 if p == n else 0.0 for p, n in itertools.product(pos, neg))
    return wins / (pos.size * neg.size)


def brute_ap(scores, labels):
    total, previous_recall = 0.0, 0.0
    for t in sorted(set(scores.tolist()), reverse=True):
        called = scores >= t
        recall = (called & labels).sum() / labels.sum()
        total += (recall - previous_recall) * (called & labels).sum() / called.sum()
        previous_recall = recall
    return total


def test_published_example():
    # scikit-learn's documentation example for roc_auc_score and average_precision_score
    scores, labels = np.array([0.1, 0.4, 0.35, 0.8]), np.array([0, 0, 1, 1], bool)
    assert roc_auc(scores, labels) == pytest.approx(0.75)
    assert average_precision(scores, labels) == pytest.approx(0.8333333, abs=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_auc_and_ap_equal_brute_force_with_ties(seed):
    rng = np.random.default_rng(seed)
    scores = np.round(rng.random(60), 1)           # many ties
    labels = rng.random(60) < 0.3
    assert roc_auc(scores, labels) == pytest.approx(brute_auc(scores, labels), abs=1e-12)
    assert average_precision(scores, labels) == pytest.approx(brute_ap(scores, labels), abs=1e-12)


def test_probability_scores():
    p = np.array([0.0, 0.2, 0.9, 1.0])
    y = np.array([0, 0, 1, 0], bool)
    assert brier_score(p, y) == pytest.approx((0 + 0.04 + 0.01 + 1.0) / 4)
    assert log_loss(p, y) == pytest.approx(-(math.log(1 - 1e-6) + math.log(0.8) + math.log(0.9) + math.log(1e-6)) / 4)
    # bins: [0, 0.1) holds 0.0; [0.2, 0.3) holds 0.2; [0.9, 1.0] holds 0.9 and 1.0 (one hit)
    assert expected_calibration_error(p, y) == pytest.approx((0 + 0.2 + abs(1.9 - 1)) / 4)
    assert rates_at(p, y, 0.65) == (1.0, pytest.approx(1 / 3))
    assert math.isnan(roc_auc(p, np.zeros(4, bool)))


def test_uncertainty_correlation():
    error = np.linspace(0, 1, 50)
    assert uncertainty_correlation(error ** 2, error) == pytest.approx(1.0)
    assert uncertainty_correlation(-error, error) == pytest.approx(-1.0)
    assert math.isnan(uncertainty_correlation(np.ones(50), error))


@pytest.mark.parametrize("seed", range(3))
def test_ranks_and_spearman_equal_scipy_with_ties(seed):
    from scipy import stats

    from radarmap.metrics import average_ranks

    rng = np.random.default_rng(seed)
    a, b = np.round(rng.random(5000), 2), np.round(rng.normal(size=5000), 1)
    b[::7] = a[::7]                      # correlated, with ties in both
    np.testing.assert_array_equal(average_ranks(a), stats.rankdata(a))
    assert uncertainty_correlation(a, b) == pytest.approx(stats.spearmanr(a, b).statistic, abs=1e-12)


def test_tie_midpoints_do_not_overflow_the_int32_positions_of_a_large_sample():
    from radarmap.metrics import tie_midpoints

    n = 2**31 - 1                                        # the largest sample ranked with int32 positions
    bounds = np.array([0, 2**30 + 5, n - 1, n], dtype=np.int32)
    expected = [(0 + 2**30 + 5 + 1) / 2, (2**30 + 5 + n - 1 + 1) / 2, (n - 1 + n + 1) / 2]
    assert tie_midpoints(bounds).tolist() == expected


def test_auc_equals_the_rank_sum_on_a_large_tied_sample():
    from scipy import stats

    rng = np.random.default_rng(7)
    scores = np.round(rng.beta(2, 5, 200_000), 3)
    labels = rng.random(scores.size) < scores
    n_pos = labels.sum()
    n_neg = labels.size - n_pos
    mann_whitney = (stats.rankdata(scores)[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg)
    assert roc_auc(scores, labels) == pytest.approx(mann_whitney, abs=1e-12)


def test_evaluate_scores_only_observed_scorable_cells():
    grid = GridSpec(resolution_m=1.0, size_m=(4.0, 1.0))
    truth = GroundTruth(grid, np.array([[True, True, False, False]]), np.array([[True, False, True, True]]))
    mean = np.array([[0.9, 0.1, 0.2, 0.7]])
    observed = np.array([[1, 1, 1, 0]])
    result = evaluate(OccupancyMap(grid, mean, mean * (1 - mean), observed, "x"), truth)
    assert result["cells_scored"] == 2 and result["cells_occupied"] == 1     # cell 1 unscorable, 3 unobserved
    assert result["roc_auc"] == 1.0 and result["brier"] == pytest.approx((0.01 + 0.04) / 2)
    assert result["recall_at_065"] == 1.0 and result["false_positive_rate_at_065"] == 0.0


@pytest.mark.parametrize("threshold", [0.65, 0.5, 0.9])
def test_metric_names_are_the_keys_evaluate_returns_in_order(threshold):
    grid = GridSpec(resolution_m=1.0, size_m=(3.0, 1.0))
    truth = GroundTruth(grid, np.array([[True, False, False]]), np.ones((1, 3), bool))
    mean = np.array([[0.8, 0.3, 0.6]])
    result = evaluate(OccupancyMap(grid, mean, mean * (1 - mean), np.ones((1, 3), int), "x"), truth, threshold)
    assert tuple(result) == metric_names(threshold)
    assert metric_names() == metric_names(0.65) and "recall_at_065" in metric_names()


def test_resampling_truth_keeps_thin_objects_and_handles_finer_maps():
    fine = GridSpec(resolution_m=0.1, size_m=(2.0, 2.0), origin_m=(0.0, 0.0))
    occupied = np.zeros(fine.shape, bool)
    occupied[13, 7] = True                       # a lamp post 0.1 m wide at (0.75, 1.35)
    truth = GroundTruth(fine, occupied, np.ones(fine.shape, bool))
    coarse = resample_truth(truth, GridSpec(resolution_m=0.5, size_m=(2.0, 2.0), origin_m=(0.0, 0.0)))
    assert np.argwhere(coarse.occupied).tolist() == [[2, 1]]
    finer = resample_truth(truth, GridSpec(resolution_m=0.05, size_m=(2.0, 2.0), origin_m=(0.0, 0.0)))
    assert np.argwhere(finer.occupied).tolist() == [[26, 14], [26, 15], [27, 14], [27, 15]]
    outside = resample_truth(truth, GridSpec(resolution_m=0.5, size_m=(2.0, 2.0), origin_m=(-1.0, 0.0)))
    assert not outside.scorable[:, :2].any() and outside.occupied.sum() == 1


def test_roc_curve_area_is_the_auc_and_calibration_bins_by_hand():
    from radarmap.metrics import calibration_curve, roc_curve

    rng = np.random.default_rng(3)
    labels = rng.random(500) < 0.2
    scores = np.round(rng.random(500) + labels * 0.4, 2)             # rounded: many ties
    fpr, tpr = roc_curve(scores, labels)
    assert fpr[0] == tpr[0] == 0.0 and fpr[-1] == tpr[-1] == 1.0 and np.all(np.diff(fpr) >= 0)
    assert np.sum(np.diff(fpr) * (tpr[1:] + tpr[:-1]) / 2) == pytest.approx(roc_auc(scores, labels), abs=1e-12)
    p = rng.random(300)
    y = rng.random(300) < p
    predicted, observed, count = calibration_curve(p, y, n_bins=5)
    for k in range(5):
        inside = (p >= k / 5) & (p < (k + 1) / 5)
        assert count[k] == inside.sum()
        assert predicted[k] == pytest.approx(p[inside].mean()) and observed[k] == pytest.approx(y[inside].mean())
    assert roc_curve(scores, np.zeros(500, bool))[0].size == 0
