"""The next-scan predictive score (method.md 12): how well the map built so far predicts each
new scan's decisions, with no ground truth.

Before scan ``t`` updates the map, each of its informative bins ``b`` whose centre lies in a
cell ``c`` of the grid has the predicted probability of detection
``q_b = m_c theta_d,b + (1 - m_c) theta_fa,b``, with ``m_c`` the cell's mean before the update
(the prior where the cell was never observed) and the bin's own mean likelihoods. The score
is the mean log-likelihood per bin of the actual decisions, ``z log q + (1 - z) log(1 - q)``
(nats; ``q`` clipped to ``[1e-6, 1 - 1e-6]``), and the ROC AUC of ``q`` against ``z``, pooled
over the scans after a warm-up.

It is computed twice: under the run's own likelihoods, and under one reference model common
to every configuration, the constant model of the classical map (0.7 after a detection, 0.4
after a miss, from a prior of 0.5) as forward likelihoods: ``theta_d = 7/15``,
``theta_fa = 1/5``. Under the reference, ``q`` is increasing in ``m``, so its AUC is that of
the map's means themselves.

The AUC comes from histograms of ``q`` in bins a 256th of an octave of ``q`` (of ``1 - q`` above
1/2) wide, ties within a bin counted a half: it differs from the exact AUC by at most half the
share of detected-missed pairs that fall into one bin (``roc_auc_tie_share``, reported), and
not at all where ``q`` takes few values.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

from .errors import DataError

Q_CLIP = 1e-6
SUB_BINS = 256                                  # bins per octave of q (or of 1 - q above 1/2)
_EXPONENT_MIN = math.frexp(Q_CLIP)[1]
AUC_BINS = 2 * (1 - _EXPONENT_MIN) * SUB_BINS
CHUNKS = 8
WARM_UP_SCANS = 5
REFERENCE_THETA_D = 7.0 / 15.0
REFERENCE_THETA_FA = 1.0 / 5.0
REFERENCE_MODEL = "constant theta_d = 7/15, theta_fa = 1/5 (the 0.7/0.4 inverse sensor model from a 0.5 prior)"


def auc_from_histograms(positives: np.ndarray, negatives: np.ndarray) -> float | None:
    """The Mann-Whitney AUC of two histograms over the same ascending bins, ties counted a half.

    Parameters
    ----------
    positives, negatives : ndarray of int, shape (n_bins,)
        Counts of detected and missed bins per bin of ``q``.

    Returns
    -------
    float or None
        None where either class is empty.
    """
    n_pos, n_neg = int(positives.sum()), int(negatives.sum())
    if n_pos == 0 or n_neg == 0:
        return None
    below = np.cumsum(negatives) - negatives
    wins = np.dot(positives.astype(float), below + 0.5 * negatives)
    return float(wins / (float(n_pos) * float(n_neg)))


def tie_share(positives: np.ndarray, negatives: np.ndarray) -> float | None:
    """The share of positive-negative pairs in one bin: twice the AUC's largest error from binning."""
    n_pos, n_neg = int(positives.sum()), int(negatives.sum())
    if n_pos == 0 or n_neg == 0:
        return None
    return float(np.dot(positives.astype(float), negatives) / (float(n_pos) * float(n_neg)))


@numba.njit(cache=True, nogil=True, inline="always")
def _bin_of(q):
    # q in [Q_CLIP, 1 - Q_CLIP]: its octave and SUB_BINS steps within it, mirrored above 1/2
    # (1 - q is exact there): increasing in q, bins 1/SUB_BINS of q (or 1 - q) wide, relatively
    if q <= 0.5:
        mantissa, exponent = math.frexp(q)
        return (exponent - _EXPONENT_MIN) * SUB_BINS + int((mantissa - 0.5) * 2.0 * SUB_BINS)
    mantissa, exponent = math.frexp(1.0 - q)
    return AUC_BINS - 1 - ((exponent - _EXPONENT_MIN) * SUB_BINS + int((mantissa - 0.5) * 2.0 * SUB_BINS))


@numba.njit(cache=True, nogil=True, inline="always")
def _clip(q):
    return min(max(q, Q_CLIP), 1.0 - Q_CLIP)


@numba.njit(cache=True, nogil=True)
def _score_rows(of_bin, mean, detected, theta_d, theta_fa, reference_hit, reference_miss, reference_bin, first,
                last, sums, histograms):
    # rows first..last-1: the log-likelihood sums (own, reference), the bins scored and the
    # bins whose q is NaN (not scored) into sums, the (own, reference) x (detected, missed)
    # histograms into histograms. The reference terms are the measurements' own (bin -1 where
    # q is NaN); consecutive bins of a cell mostly repeat their inputs, so the last bin's own
    # terms are reused where they do.
    n_bins = of_bin.shape[1]
    own, ref, count, not_a_number = 0.0, 0.0, 0, 0
    last_m, last_d, last_fa, last_z = np.nan, np.nan, np.nan, False
    ll, index = 0.0, 0
    for a in range(first, last):
        for k in range(n_bins):
            j = of_bin[a, k]
            if j < 0:
                continue
            m, d, fa, z = mean[j], theta_d[a, k], theta_fa[a, k], detected[a, k]
            if m != last_m or d != last_d or fa != last_fa or z != last_z:
                q = _clip(m * d + (1.0 - m) * fa)
                if q != q or reference_bin[j] < 0:
                    # _bin_of(NaN) would index far outside the histograms
                    not_a_number += 1
                    continue
                ll, index = (math.log(q) if z else math.log1p(-q)), _bin_of(q)
                last_m, last_d, last_fa, last_z = m, d, fa, z
            side = 0 if z else 1
            own += ll
            ref += reference_hit[j] if z else reference_miss[j]
            histograms[0, side, index] += 1
            histograms[1, side, reference_bin[j]] += 1
            count += 1
    sums[0], sums[1], sums[2], sums[3] = own, ref, count, not_a_number


@numba.njit(cache=True, nogil=True, parallel=True)
def _reference_terms(of_bin, mean, ref_d, ref_fa):
    """Per measurement some bin refers to: the reference model's log q, log(1 - q) and bin of q."""
    n_az = of_bin.shape[0]
    part_limit = np.zeros(CHUNKS, dtype=np.int64)
    for c in numba.prange(CHUNKS):
        for a in range(c * n_az // CHUNKS, (c + 1) * n_az // CHUNKS):
            for j in of_bin[a]:
                part_limit[c] = max(part_limit[c], j + 1)
    # the bins' measurements come first (the cells crossed by beams, which hold none, after them)
    used = min(part_limit.max(), mean.size)
    hit, miss = np.empty(used), np.empty(used)
    index = np.empty(used, dtype=np.int64)
    for j in numba.prange(used):
        q = _clip(mean[j] * ref_d + (1.0 - mean[j]) * ref_fa)
        hit[j], miss[j], index[j] = math.log(q), math.log1p(-q), -1 if q != q else _bin_of(q)
    return hit, miss, index


@numba.njit(cache=True, nogil=True, parallel=True)
def _score_bins(of_bin, mean, detected, theta_d, theta_fa, ref_d, ref_fa, sums, histograms):
    # a fixed number of chunks of rows, each with its own sums and histograms, added in chunk
    # order: the same numbers for any thread count
    n_az = of_bin.shape[0]
    reference_hit, reference_miss, reference_bin = _reference_terms(of_bin, mean, ref_d, ref_fa)
    part_sums = np.zeros((CHUNKS, 4))
    part_hist = np.zeros((CHUNKS, 2, 2, AUC_BINS), dtype=np.int64)
    for c in numba.prange(CHUNKS):
        _score_rows(of_bin, mean, detected, theta_d, theta_fa, reference_hit, reference_miss, reference_bin,
                    c * n_az // CHUNKS, (c + 1) * n_az // CHUNKS, part_sums[c], part_hist[c])
    for c in range(CHUNKS):
        for i in range(4):
            sums[i] += part_sums[c, i]
        histograms += part_hist[c]


class PredictiveScore:
    """The run's next-scan predictive score, accumulated scan by scan.

    Parameters
    ----------
    warm_up_scans : int
        Scans that update the map without being scored.
    """

    def __init__(self, warm_up_scans: int = WARM_UP_SCANS) -> None:
        self.warm_up_scans = int(warm_up_scans)
        self.scans_seen = 0
        self.sums = np.zeros(3)
        self.histograms = np.zeros((2, 2, AUC_BINS), dtype=np.int64)
        self.per_scan: list[list[float | None]] = []

    def add(self, scan_index: int, of_bin: np.ndarray, prior_mean: np.ndarray, detected: np.ndarray,
            theta_d: np.ndarray, theta_fa: np.ndarray) -> None:
        """Score one scan's decisions under the map before its update (after the warm-up).

        Parameters
        ----------
        scan_index : int
            The scan's index in its source.
        of_bin : ndarray of int32, shape (n_azimuths, n_bins)
            ``CellMeasurements.of_bin``: each bin's measurement, -1 for none.
        prior_mean : ndarray, shape (n_measurements,)
            Occupancy of the measurements' cells before the update.
        detected : ndarray of bool, shape (n_azimuths, n_bins)
        theta_d, theta_fa : ndarray
            The bins' mean likelihoods, broadcastable to (n_azimuths, n_bins).

        Raises
        ------
        DataError
            If a bin's probability of detection is NaN (NaN likelihoods or map means): the
            score is left as it was.
        """
        self.scans_seen += 1
        if self.scans_seen <= self.warm_up_scans:
            return
        shape = of_bin.shape
        # added to copies of the totals, kept only if every bin was scored
        sums, histograms = np.append(self.sums, 0.0), self.histograms.copy()
        _score_bins(of_bin, np.ascontiguousarray(prior_mean, dtype=np.float64), detected,
                    np.broadcast_to(np.asarray(theta_d, dtype=np.float64), shape),
                    np.broadcast_to(np.asarray(theta_fa, dtype=np.float64), shape),
                    REFERENCE_THETA_D, REFERENCE_THETA_FA, sums, histograms)
        if sums[3]:
            raise DataError(f"predictive score, scan {scan_index}: {int(sums[3])} bins have no probability of "
                            "detection (NaN in their theta_d or theta_fa, or in the map's mean before the update); "
                            "expected numbers")
        before, scan_hist = self.sums, histograms - self.histograms
        self.sums, self.histograms = sums[:3], histograms
        n = self.sums[2] - before[2]
        self.per_scan.append([
            int(scan_index), int(n),
            None if n == 0 else float((self.sums[0] - before[0]) / n),
            auc_from_histograms(scan_hist[0, 0], scan_hist[0, 1]),
            None if n == 0 else float((self.sums[1] - before[1]) / n),
            auc_from_histograms(scan_hist[1, 0], scan_hist[1, 1]),
        ])

    def summary(self) -> dict[str, Any]:
        """What ``run.json`` records as ``predictive_score``.

        Returns
        -------
        dict
            ``warm_up_scans``, ``scans_scored``, ``bins_scored``; under ``own`` and ``reference``
            the ``log_likelihood_per_bin`` (nats), ``roc_auc`` and its ``roc_auc_tie_share``
            (None before any bin is scored); the reference ``model``; ``per_scan``: rows of scan index, bins, and the
            two scores under each model.
        """
        n = int(self.sums[2])

        def model(i: int) -> dict[str, Any]:
            return {"log_likelihood_per_bin": float(self.sums[i] / n) if n else None,
                    "roc_auc": auc_from_histograms(self.histograms[i, 0], self.histograms[i, 1]),
                    "roc_auc_tie_share": tie_share(self.histograms[i, 0], self.histograms[i, 1])}

        return {
            "warm_up_scans": self.warm_up_scans,
            "scans_scored": len(self.per_scan),
            "bins_scored": n,
            "own": model(0),
            "reference": {**model(1), "model": REFERENCE_MODEL},
            "per_scan_columns": ["scan", "bins", "own_log_likelihood_per_bin", "own_roc_auc",
                                 "reference_log_likelihood_per_bin", "reference_roc_auc"],
            "per_scan": self.per_scan,
        }

    def state(self) -> dict[str, np.ndarray]:
        """The accumulated score, as arrays for a checkpoint."""
        rows = np.array([[np.nan if v is None else v for v in row] for row in self.per_scan], dtype=float)
        return {"scans_seen": np.array(self.scans_seen), "sums": self.sums.copy(),
                "histograms": self.histograms.copy(), "per_scan": rows.reshape(-1, 6)}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Continue from :meth:`state`'s arrays."""
        self.scans_seen = int(state["scans_seen"])
        self.sums = np.array(state["sums"], dtype=float)
        self.histograms = np.array(state["histograms"], dtype=np.int64)
        self.per_scan = [[int(r[0]), int(r[1]), *(None if math.isnan(v) else float(v) for v in r[2:])]
                         for r in np.asarray(state["per_scan"]).reshape(-1, 6)]
