"""Map quality against ground truth (method.md section 7).

Scored cells are those the map observed and the truth marks scorable. Occupied cells are rare,
so besides ROC AUC the report has average precision and the recall / false-positive pair at
nav2's 0.65 threshold.
"""

from __future__ import annotations

import math

import numpy as np

from .mapio import resample_truth
from .types import GroundTruth, OccupancyMap

LOG_LOSS_EPS = 1e-6
#: nav2's occupied threshold: :func:`evaluate` reports recall and false-positive rate there by default
OCCUPIED_THRESHOLD = 0.65


def _descending_counts(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True and false positives above each distinct score threshold, from the highest down.

    One sort serves ROC AUC, average precision and the ROC curve; no temporary is larger
    than one integer per score.

    Returns
    -------
    tp, fp : ndarray of int64, shape (n_thresholds,)
        Cumulative counts of occupied and free cells with a score at or above each threshold.
    """
    order = np.argsort(scores)[::-1]      # ties in any order: only a tie group's totals count
    ordered = scores[order]
    hits = labels[order]
    del order
    last_of_each = np.flatnonzero(ordered[1:] != ordered[:-1])
    del ordered
    last_of_each = np.append(last_of_each, hits.size - 1)
    tp = np.cumsum(hits, dtype=np.int64)[last_of_each]
    return tp, (last_of_each + 1) - tp


def _auc_of(tp: np.ndarray, fp: np.ndarray) -> float:
    """Mann-Whitney U with ties half, from the counts of :func:`_descending_counts`, exactly.

    ``2 U = sum_k (fp_k - fp_{k-1}) (tp_k + tp_{k-1})`` in integers (the trapezoidal area
    under the ROC curve).
    """
    tp, fp = np.r_[0, tp], np.r_[0, fp]
    twice_u = int(np.sum(np.diff(fp) * (tp[1:] + tp[:-1])))
    return twice_u / (2 * int(tp[-1]) * int(fp[-1]))


def _ap_of(tp: np.ndarray, fp: np.ndarray) -> float:
    """Average precision from the counts of :func:`_descending_counts`."""
    precision = tp / (tp + fp)
    return float(np.sum(np.diff(np.r_[0, tp]) * precision) / tp[-1])


def _as_scores(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(scores, dtype=float).ravel(), np.asarray(labels, dtype=bool).ravel()


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve: P(score of an occupied cell > score of a free one), ties half.

    The Mann-Whitney U statistic, counted in integers. NaN if one class is empty.
    """
    scores, labels = _as_scores(scores, labels)
    n_pos = int(labels.sum())
    if n_pos == 0 or n_pos == labels.size:
        return math.nan
    return _auc_of(*_descending_counts(scores, labels))


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """Average precision: ``sum_n (R_n - R_{n-1}) P_n`` over the distinct score thresholds,
    from the highest down. NaN without occupied cells."""
    scores, labels = _as_scores(scores, labels)
    if not labels.any():
        return math.nan
    return _ap_of(*_descending_counts(scores, labels))


def brier_score(probability: np.ndarray, labels: np.ndarray) -> float:
    """Mean squared difference between probability and outcome."""
    p = np.asarray(probability, dtype=float)
    return float(np.mean((p - np.asarray(labels, dtype=float)) ** 2))


def log_loss(probability: np.ndarray, labels: np.ndarray, eps: float = LOG_LOSS_EPS) -> float:
    """Mean negative log-likelihood, probabilities clipped to ``[eps, 1 - eps]``."""
    p = np.asarray(probability, dtype=float)
    likelihood = np.where(np.asarray(labels, dtype=bool), p, 1.0 - p)
    np.clip(likelihood, eps, 1.0 - eps, out=likelihood)
    return float(-np.mean(np.log(likelihood, out=likelihood)))


def expected_calibration_error(probability: np.ndarray, labels: np.ndarray, n_bins: int = 10) -> float:
    """Weighted mean of ``|mean probability - observed frequency|`` over equal-width bins."""
    p = np.asarray(probability, dtype=float).ravel()
    y = np.asarray(labels, dtype=float).ravel()
    which = np.minimum((p * n_bins).astype(int), n_bins - 1)
    count = np.bincount(which, minlength=n_bins)
    gap = np.abs(np.bincount(which, weights=p, minlength=n_bins) - np.bincount(which, weights=y, minlength=n_bins))
    return float(gap.sum() / max(count.sum(), 1))


def rates_at(probability: np.ndarray, labels: np.ndarray, threshold: float) -> tuple[float, float]:
    """Recall of occupied cells and false-positive rate of free cells when ``p > threshold``."""
    called = np.asarray(probability) > threshold
    labels = np.asarray(labels, dtype=bool)
    recall = float(called[labels].mean()) if labels.any() else math.nan
    fpr = float(called[~labels].mean()) if (~labels).any() else math.nan
    return recall, fpr


def average_ranks(values: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
    """Ranks from 1, ties given the mean of the ranks they span (``scipy.stats.rankdata``).

    Parameters
    ----------
    values : ndarray, shape (n,)
    out : ndarray of float64, shape (n,), optional
        Where to write the ranks; may be ``values`` itself.

    Returns
    -------
    ndarray of float64, shape (n,)
    """
    values = np.asarray(values, dtype=float).ravel()
    n = values.size
    index = np.int32 if n < 2**31 else np.int64          # a scored city is a few arrays of its cells
    order = np.argsort(values).astype(index)
    ordered = values[order]
    starts = np.flatnonzero(np.r_[True, ordered[1:] != ordered[:-1]]).astype(index)
    del ordered
    bounds = np.append(starts, index(n))
    del starts
    midpoints = tie_midpoints(bounds)
    counts = np.diff(bounds)
    del bounds
    ranks = np.empty(n) if out is None else out
    ranks[order] = np.repeat(midpoints, counts)
    return ranks


def tie_midpoints(bounds: np.ndarray) -> np.ndarray:
    """The mean rank (from 1) of each run of ties ``[bounds[i], bounds[i + 1])`` of sorted positions.

    Parameters
    ----------
    bounds : ndarray of int32 or int64, shape (m + 1,)
        Increasing positions, the last the sample's size.

    Returns
    -------
    ndarray of float64, shape (m,)
    """
    # in float64: two int32 positions past 2**30 would overflow their sum
    return (bounds[:-1].astype(np.float64) + bounds[1:] + 1.0) / 2.0


def _spearman_consuming(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rho of two float64 arrays, overwriting both with their centred ranks."""
    for values in (a, b):
        average_ranks(values, out=values)
        values -= values.mean()
    return float(np.dot(a, b) / math.sqrt(np.dot(a, a) * np.dot(b, b)))


def uncertainty_correlation(std: np.ndarray, abs_error: np.ndarray) -> float:
    """Spearman rank correlation between reported standard deviation and absolute error
    (positive when the reported uncertainty is informative); NaN if either is constant.

    The Pearson correlation of the two :func:`average_ranks`, as ``scipy.stats.spearmanr``."""
    std, abs_error = np.asarray(std, dtype=float).ravel(), np.asarray(abs_error, dtype=float).ravel()
    if std.size < 3 or np.ptp(std) == 0 or np.ptp(abs_error) == 0:
        return math.nan
    return _spearman_consuming(std.copy(), abs_error.copy())


def roc_curve(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """False- and true-positive rates at every distinct score threshold, from the highest down.

    Returns
    -------
    fpr, tpr : ndarray, shape (n_thresholds + 1,)
        Starting at (0, 0) and ending at (1, 1); the trapezoidal area under them is
        :func:`roc_auc`. Empty arrays if one class is empty.
    """
    scores, labels = _as_scores(scores, labels)
    n_pos = int(labels.sum())
    n_neg = labels.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return np.empty(0), np.empty(0)
    tp, fp = _descending_counts(scores, labels)
    return np.r_[0.0, fp / n_neg], np.r_[0.0, tp / n_pos]


def calibration_curve(probability: np.ndarray, labels: np.ndarray,
                      n_bins: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reliability diagram over equal-width bins of the predicted probability.

    Returns
    -------
    predicted, observed : ndarray, shape (n_bins,)
        Mean predicted probability and frequency of occupied cells per bin (NaN where empty).
    count : ndarray of int, shape (n_bins,)
    """
    p = np.asarray(probability, dtype=float).ravel()
    y = np.asarray(labels, dtype=float).ravel()
    which = np.minimum((p * n_bins).astype(int), n_bins - 1)
    count = np.bincount(which, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        predicted = np.bincount(which, weights=p, minlength=n_bins) / count
        observed = np.bincount(which, weights=y, minlength=n_bins) / count
    return predicted, observed, count


def curves(occupancy_map: OccupancyMap, truth: GroundTruth) -> dict[str, np.ndarray]:
    """The ROC and calibration curves of a map over the cells :func:`evaluate` scores.

    Returns
    -------
    dict
        ``roc_fpr``, ``roc_tpr`` (see :func:`roc_curve`), ``calibration_predicted``,
        ``calibration_observed``, ``calibration_count`` (see :func:`calibration_curve`).
    """
    truth = resample_truth(truth, occupancy_map.spec)
    scored = (occupancy_map.observations > 0) & truth.scorable
    p, y = occupancy_map.mean[scored], truth.occupied[scored]
    fpr, tpr = roc_curve(p, y)
    predicted, observed, count = calibration_curve(p, y)
    return {"roc_fpr": fpr, "roc_tpr": tpr, "calibration_predicted": predicted,
            "calibration_observed": observed, "calibration_count": count}


def metric_names(threshold: float = OCCUPIED_THRESHOLD) -> tuple[str, ...]:
    """The names of the metrics :func:`evaluate` returns for ``threshold``, in its order.

    Parameters
    ----------
    threshold : float
        The occupancy probability above which a cell is called occupied; it names the recall
        and false-positive-rate metrics (``recall_at_065`` for 0.65).

    Returns
    -------
    tuple of str
        ``cells_scored``, ``cells_occupied``, ``roc_auc``, ``average_precision``, ``brier``,
        ``log_loss``, ``ece``, ``recall_at_<tag>``, ``false_positive_rate_at_<tag>``,
        ``std_error_spearman``.

    Examples
    --------
    >>> metric_names()[7:9]
    ('recall_at_065', 'false_positive_rate_at_065')
    """
    tag = f"{threshold:.2f}".replace("0.", "0")
    return ("cells_scored", "cells_occupied", "roc_auc", "average_precision", "brier", "log_loss", "ece",
            f"recall_at_{tag}", f"false_positive_rate_at_{tag}", "std_error_spearman")


def evaluate(occupancy_map: OccupancyMap, truth: GroundTruth,
             threshold: float = OCCUPIED_THRESHOLD) -> dict[str, float | int]:
    """Every metric of method.md section 7 for a map against ground truth.

    Truth on a different grid is resampled to the map's (see :func:`radarmap.mapio.resample_truth`).

    Returns
    -------
    dict
        The metrics named by :func:`metric_names` for ``threshold``, in that order.
    """
    truth = resample_truth(truth, occupancy_map.spec)
    scored = (occupancy_map.observations > 0) & truth.scorable
    p = occupancy_map.mean[scored]
    y = truth.occupied[scored]
    n_pos = int(y.sum())
    recall, fpr = rates_at(p, y, threshold)
    # one sort for ROC AUC and average precision; arrays freed as soon as they are spent, so
    # that scoring a city-sized map needs a few arrays of its scored cells at a time
    tp, fp = _descending_counts(p, y) if n_pos else (None, None)
    auc = _auc_of(tp, fp) if 0 < n_pos < p.size else math.nan
    ap = _ap_of(tp, fp) if n_pos else math.nan
    del tp, fp
    brier = brier_score(p, y) if p.size else math.nan
    loss = log_loss(p, y) if p.size else math.nan
    ece = expected_calibration_error(p, y) if p.size else math.nan
    abs_error = np.abs(p - y)
    del p
    std = occupancy_map.variance[scored]
    np.sqrt(np.maximum(std, 0.0, out=std), out=std)
    spearman = (_spearman_consuming(std, abs_error)
                if std.size >= 3 and np.ptp(std) > 0 and np.ptp(abs_error) > 0 else math.nan)
    values = (int(scored.sum()), n_pos, auc, ap, brier, loss, ece, recall, fpr, spearman)
    return dict(zip(metric_names(threshold), values, strict=True))


def alignment_distance(points_a: np.ndarray, points_b: np.ndarray) -> float:
    """Median distance from each point of ``points_b`` to its nearest neighbour in ``points_a``.

    Applied to the strong returns of two scans in the map frame, it measures how well their
    poses agree: walls seen twice fall on top of each other when the poses (and the sign
    conventions behind them) are right.

    Parameters
    ----------
    points_a, points_b : ndarray, shape (n, 2) and (m, 2)
    """
    from scipy import spatial

    distance, _ = spatial.cKDTree(points_a).query(points_b)
    return float(np.median(distance))
