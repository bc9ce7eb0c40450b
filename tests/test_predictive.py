"""The next-scan predictive score (method.md 12)."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from scipy.stats import mannwhitneyu

import radarmap
from radarmap.pipeline import build_pipeline
from radarmap.predictive import (
    AUC_BINS,
    Q_CLIP,
    REFERENCE_THETA_D,
    REFERENCE_THETA_FA,
    PredictiveScore,
    _bin_of,
    auc_from_histograms,
    tie_share,
)


def roc_auc_score(z, q):
    """The exact ROC AUC, ties counted a half: the Mann-Whitney U of the detected bins' q."""
    z = np.asarray(z, bool)
    return mannwhitneyu(q[z], q[~z]).statistic / (np.count_nonzero(z) * np.count_nonzero(~z))


def test_the_bins_of_q_increase_with_q_and_cover_the_clipped_range():
    q = np.concatenate([np.geomspace(Q_CLIP, 0.5, 20_000), 1.0 - np.geomspace(0.5, Q_CLIP, 20_000)[1:]])
    index = np.array([_bin_of(v) for v in q])
    assert index.min() >= 0 and index.max() <= AUC_BINS - 1 and index.max() - index.min() > 0.99 * AUC_BINS
    assert np.all(np.diff(index) >= 0)
    # a 256th of an octave: values 1 % apart never share a bin
    assert np.all(np.diff([_bin_of(v) for v in np.geomspace(1e-5, 0.4, 500)]) > 0)


def test_the_histogram_auc_equals_the_exact_where_q_takes_few_values_and_is_bounded_otherwise():
    rng = np.random.default_rng(3)
    z = rng.random(20_000) < 0.3
    for q in (rng.choice([0.01, 0.2, 0.21, 0.6, 0.9], z.size) * np.where(z, 1.0, 0.999),
              np.clip(rng.beta(2, 5, z.size) + 0.2 * z, Q_CLIP, 1 - Q_CLIP)):
        index = np.array([_bin_of(v) for v in q])
        positives = np.bincount(index[z], minlength=AUC_BINS)
        negatives = np.bincount(index[~z], minlength=AUC_BINS)
        exact = roc_auc_score(z, q)
        assert abs(auc_from_histograms(positives, negatives) - exact) <= 0.5 * tie_share(positives, negatives) + 1e-12
    few = np.array([0.01, 0.2, 0.6])[rng.integers(0, 3, z.size)]
    index = np.array([_bin_of(v) for v in few])
    assert auc_from_histograms(np.bincount(index[z], minlength=AUC_BINS), np.bincount(index[~z], minlength=AUC_BINS)) \
        == pytest.approx(roc_auc_score(z, few), abs=1e-12)
    assert auc_from_histograms(np.ones(4, int), np.zeros(4, int)) is None


def brute_force_scores(of_bin, mean, detected, theta_d, theta_fa):
    """Log-likelihood per bin and AUC of the scored bins, by whole-array numpy and scipy."""
    use = of_bin >= 0
    m = mean[of_bin[use]]
    z = detected[use]
    out = []
    for d, fa in ((np.broadcast_to(theta_d, use.shape)[use], np.broadcast_to(theta_fa, use.shape)[use]),
                  (REFERENCE_THETA_D, REFERENCE_THETA_FA)):
        q = np.clip(m * d + (1 - m) * fa, Q_CLIP, 1 - Q_CLIP)
        out.append((np.mean(np.where(z, np.log(q), np.log1p(-q))), roc_auc_score(z, q)))
    return out


def test_the_score_equals_a_brute_force_computation_for_any_thread_count():
    rng = np.random.default_rng(5)
    shape, n_cells = (64, 300), 2_000
    of_bin = np.where(rng.random(shape) < 0.9, rng.integers(0, n_cells, shape), -1).astype(np.int32)
    mean = rng.choice([0.5, 0.1, 0.95], n_cells) * rng.choice([1.0, 0.98], n_cells)
    theta_d = rng.uniform(0.3, 0.9, shape)
    truth = rng.random(n_cells) < 0.2
    detected = np.where(truth[np.maximum(of_bin, 0)], rng.random(shape) < 0.6, rng.random(shape) < 0.02)
    scores = []
    for threads in (1, 2):
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        score = PredictiveScore(warm_up_scans=1)
        for scan in range(3):
            score.add(scan, of_bin, mean, detected, theta_d, 1e-3)
        scores.append(score)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    one, two = (s.summary() for s in scores)
    assert one == two
    assert one["scans_scored"] == 2 and one["bins_scored"] == 2 * np.count_nonzero(of_bin >= 0)
    (own_ll, own_auc), (ref_ll, ref_auc) = brute_force_scores(of_bin, mean, detected, theta_d, 1e-3)
    for name, ll, auc in (("own", own_ll, own_auc), ("reference", ref_ll, ref_auc)):
        assert one[name]["log_likelihood_per_bin"] == pytest.approx(ll, rel=1e-12)
        assert abs(one[name]["roc_auc"] - auc) <= 0.5 * one[name]["roc_auc_tie_share"] + 1e-12
    restored = PredictiveScore(warm_up_scans=1)
    restored.restore(scores[0].state())
    assert restored.summary() == one


@pytest.mark.parametrize("where", ["theta_d", "theta_fa", "map mean"])
def test_a_nan_probability_of_detection_is_an_error_that_leaves_the_score_as_it_was(where):
    """NaN likelihoods (a third-party estimator's) or NaN map means give no probability to bin:
    a clear error, not a histogram index far outside the histograms."""
    rng = np.random.default_rng(2)
    shape, n_cells = (8, 50), 40
    of_bin = rng.integers(0, n_cells, shape).astype(np.int32)
    mean, theta_d, theta_fa = rng.uniform(0.1, 0.9, n_cells), rng.uniform(0.3, 0.9, shape), np.full(shape, 1e-3)
    detected = rng.random(shape) < 0.3
    score = PredictiveScore(warm_up_scans=0)
    score.add(0, of_bin, mean, detected, theta_d, theta_fa)
    before = score.summary()
    bad = {"theta_d": theta_d.copy(), "theta_fa": theta_fa.copy(), "map mean": mean.copy()}[where]
    bad.flat[[3, 17]] = np.nan
    arguments = {"theta_d": theta_d, "theta_fa": theta_fa, "map mean": mean, where: bad}
    n_nan = 2 if where != "map mean" else int(np.isin(of_bin, [3, 17]).sum())
    with pytest.raises(radarmap.DataError, match=f"predictive score, scan 1: {n_nan} bins have no probability"):
        score.add(1, of_bin, arguments["map mean"], detected, arguments["theta_d"], arguments["theta_fa"])
    assert score.summary() == before


class _FixedBelief:
    """A stand-in filter: its belief comes from a rule, not from the scans."""

    def __init__(self, belief):
        self.belief = belief
        self.detected_cells: set[int] = set()

    def update(self, measurements):
        self.detected_cells.update(measurements.cells[measurements.detected].tolist())

    def mean_at(self, cells):
        return self.belief(self, cells)


@pytest.fixture(scope="module")
def carpark_scores():
    """The car park's predictive scores of three beliefs: the truth, 0.5 everywhere, every detection."""
    config = radarmap.read_config("default", ["source.n_scans=30", "source.n_azimuths=200", "output.exporters=[]",
                                              "output.predictive_warm_up_scans=3"])
    truth = None
    beliefs = {
        "truth": lambda f, cells: np.where(truth[cells], 0.9, 0.05),
        "half": lambda f, cells: np.full(cells.size, 0.5),
        "every detection": lambda f, cells: np.where(np.isin(cells, list(f.detected_cells)), 1.0 - 1e-9, 0.5),
    }
    out = {}
    for name, belief in beliefs.items():
        pipeline = build_pipeline(config).pipeline
        if truth is None:
            gt = pipeline.source.ground_truth(pipeline.store.spec)
            truth = gt.occupied.ravel()
        pipeline.filter = _FixedBelief(belief)
        for _ in pipeline.steps():
            pass
        out[name] = pipeline.score.summary()
    return out


def test_a_map_that_knows_the_truth_predicts_the_next_scans_best(carpark_scores):
    truth, half, believing = (carpark_scores[k] for k in ("truth", "half", "every detection"))
    assert truth["scans_scored"] == 27 and truth["bins_scored"] > 1_000_000
    for model in ("own", "reference"):
        ll = {k: s[model]["log_likelihood_per_bin"] for k, s in carpark_scores.items()}
        auc = {k: s[model]["roc_auc"] for k, s in carpark_scores.items()}
        assert ll["truth"] > ll["half"] and ll["truth"] > ll["every detection"], (model, ll)
        # the AUC ranks by where the radar sees returns again: a map of every past detection
        # predicts that better than the truth does (measured: 0.93 against 0.76), since
        # clutter and a return's spread recur; the log-likelihood also pays for its misses
        assert auc["truth"] > auc["half"], (model, auc)
        assert auc["half"] == pytest.approx(0.5)
    assert math.isfinite(believing["own"]["log_likelihood_per_bin"])
    assert half["reference"]["model"].startswith("constant theta_d = 7/15")
