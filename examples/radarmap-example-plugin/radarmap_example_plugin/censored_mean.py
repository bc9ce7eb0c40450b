"""Censored-mean CFAR (the CMLD of Rickard and Dillard, 1977): the noise level is the mean of
the reference cells left after dropping the ``n_censored`` largest, so that up to
``n_censored`` other targets in the window do not raise the threshold.

In exponential noise of mean ``mu`` (radarmap's whitened power), Renyi's representation writes
the ``j``-th smallest of ``n`` cells as ``mu sum_{i<j} E_i / (n - i)`` with independent unit
exponentials ``E_i``, so the mean of the ``k = n - n_censored`` smallest is
``mu sum_{i<k} w_i E_i`` with ``w_i = (k - i) / (k (n - i))``. A cell of noise alone exceeds
``alpha`` times that mean with probability ``E[exp(-alpha sum_i w_i E_i)]``:

    Pfa(alpha) = prod_{i<k} 1 / (1 + alpha w_i),

CA-CFAR's ``(1 + alpha / n)^-n`` at ``k = n``. A Swerling I target of mean SNR ``S`` is
exponential of mean ``mu (1 + S)``, so ``Pd = Pfa(alpha / (1 + S))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import optimize

from radarmap import BuildContext, ConfigError, Detections, check_range

#: Reference cells sorted per block of azimuths, at most this many values at once (memory).
BLOCK_VALUES = 1 << 22


def censored_mean_weights(n: int, k: int) -> np.ndarray:
    """Weights ``w_i = (k - i) / (k (n - i))``, ``i < k``, of the unit exponentials in the mean
    of the ``k`` smallest of ``n`` unit exponentials."""
    i = np.arange(k)
    return (k - i) / (k * (n - i))


def false_alarm_probability(alpha: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``prod_i 1 / (1 + alpha w_i)``: the probability that noise exceeds ``alpha`` times the
    censored mean of weights ``weights``, for every element of ``alpha``."""
    alpha = np.asarray(alpha, dtype=float)
    log_pfa = np.zeros(alpha.shape)
    for w in weights:
        log_pfa -= np.log1p(alpha * w)
    return np.exp(log_pfa)


def threshold_factor(pfa: float, weights: np.ndarray) -> float:
    """The ``alpha`` of design ``pfa``, by ``brentq`` on ``log Pfa``: with the largest and the
    smallest weight alone, ``(pfa^(-1/k) - 1) / w`` brackets it from below and above."""
    def excess(alpha: float) -> float:
        return -float(np.log1p(alpha * weights).sum()) - math.log(pfa)
    step = math.expm1(-math.log(pfa) / len(weights))
    return optimize.brentq(excess, 0.5 * step / weights.max(), 2.0 * step / weights.min(), xtol=1e-14, rtol=1e-13)


class CensoredMeanCFAR:
    """Threshold ``alpha`` times the mean of the ``2 n_train - n_censored`` smallest reference cells.

    Bins without a full window (the first and last ``n_train + n_guard``) are not tested; their
    noise estimate is that of the nearest tested bin.
    """

    name = "censored_mean"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        pfa : float
            Design probability of false alarm, in (0, 1).
        n_train, n_guard : int
            Reference and guard cells on each side of the cell under test.
        n_censored : int
            The largest reference cells dropped, fewer than ``2 n_train``.
        """

        pfa: float = 1.0e-6
        n_train: int = 20
        n_guard: int = 2
        n_censored: int = 4

        def __post_init__(self) -> None:
            check_range("pfa", self.pfa, low=0.0, high=1.0, low_open=True, high_open=True)
            check_range("n_train", self.n_train, low=1, high=10_000)
            check_range("n_guard", self.n_guard, low=0, high=10_000)
            check_range("n_censored", self.n_censored, low=0, high=2 * self.n_train - 1)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params, self.pfa = params, params.pfa
        self.n_reference = 2 * params.n_train
        self.n_kept = self.n_reference - params.n_censored
        self.weights = censored_mean_weights(self.n_reference, self.n_kept)
        self.factor = threshold_factor(params.pfa, self.weights)

    def detect(self, power: np.ndarray) -> Detections:
        """Detect on whitened power of shape (n_azimuths, n_bins)."""
        p = self.params
        half = p.n_train + p.n_guard
        n_azimuths, n_bins = power.shape
        if n_bins <= 2 * half:
            raise ConfigError(f"detector.n_train: a window of {2 * half + 1} bins does not fit in {n_bins}")
        level = np.empty((n_azimuths, n_bins - 2 * half))       # censored mean of every full window
        rows = max(1, BLOCK_VALUES // (level.shape[1] * self.n_reference))
        for start in range(0, n_azimuths, rows):
            windows = sliding_window_view(power[start:start + rows], 2 * half + 1, axis=1)
            reference = np.concatenate([windows[..., :p.n_train], windows[..., -p.n_train:]], axis=-1)
            kept = np.partition(reference, self.n_kept - 1, axis=-1)[..., :self.n_kept]
            level[start:start + rows] = kept.mean(axis=-1)
        tested = np.zeros(n_bins, dtype=bool)
        tested[half:n_bins - half] = True
        threshold = np.full(power.shape, np.inf)
        threshold[:, tested] = self.factor * level
        return Detections(
            mask=power > threshold,
            threshold=threshold,
            noise_estimate=np.pad(level / self.weights.sum(), ((0, 0), (half, half)), mode="edge"),
            n_reference=np.where(tested, self.n_reference, 0),
            tested=tested,
            pfa=self.pfa,
        )

    def pd(self, snr: np.ndarray, detections: Detections | None = None) -> np.ndarray:
        """Swerling I probability of detection at mean SNR ``snr`` (linear); 0 at the bins of
        ``detections`` that were not tested."""
        pd = false_alarm_probability(self.factor / (1.0 + np.asarray(snr, dtype=float)), self.weights)
        return pd if detections is None else np.where(detections.tested, pd, 0.0)

    def noise_relative_variance(self, detections: Detections | None = None) -> float:
        """``Var(mu_hat) / mu^2 = sum w_i^2 / (sum w_i)^2``, the same at every tested bin."""
        return float((self.weights**2).sum() / self.weights.sum() ** 2)
