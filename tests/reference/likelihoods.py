"""References for ``radarmap_plugins.likelihoods.context_kernels``: the whole-array numpy
passes they replaced (false alarms by context, and a return's peaks only)."""

from __future__ import annotations

import numpy as np

from radarmap_plugins.likelihoods.contexts import CLEAR, CONTEXTS, NEAR, SHADOW


def context_of_bins_reference(power: np.ndarray, noise: np.ndarray, mask: np.ndarray, near_bins: int,
                              strong_snr: float) -> np.ndarray:
    """``radarmap_plugins.likelihoods.contexts.context_of_bins`` in whole-array numpy."""
    n_az, n_bins = power.shape
    rows, bins = np.nonzero(mask)
    mu = np.broadcast_to(noise, power.shape)[rows, bins]
    with np.errstate(divide="ignore", invalid="ignore"):
        snr = power[rows, bins] / mu - 1.0
    strong = (mu > 0) & (snr >= strong_snr)            # an SNR of 0 where the noise estimate is 0
    first = np.full(n_az, n_bins)
    np.minimum.at(first, rows[strong], bins[strong])
    codes = np.where(np.arange(n_bins) > first[:, None], SHADOW, CLEAR).astype(np.int8)
    codes[:, :near_bins] = NEAR
    return codes


def non_peaks_reference(power: np.ndarray, mask: np.ndarray, range_bins: int, azimuths: int) -> np.ndarray:
    """``radarmap_plugins.likelihoods.peaks.non_peaks`` in whole-array numpy."""
    n_az, n_bins = mask.shape
    rows, bins = np.nonzero(mask)
    own = power[rows, bins]
    flat = rows * n_bins + bins
    suppressed = np.zeros(rows.size, dtype=bool)
    for da in range(-azimuths, azimuths + 1):
        for dk in range(-range_bins, range_bins + 1):
            if da == 0 and dk == 0:
                continue
            r, k = (rows + da) % n_az, bins + dk
            inside = (k >= 0) & (k < n_bins)
            r, k = r[inside], k[inside]
            other = np.where(mask[r, k], power[r, k], -np.inf)
            earlier = r * n_bins + k < flat[inside]
            suppressed[inside] |= (other > own[inside]) | ((other == own[inside]) & earlier)
    out = np.zeros(mask.shape, dtype=bool)
    out[rows[suppressed], bins[suppressed]] = True
    return out


def count_false_alarms_reference(false_alarms: np.ndarray, trials: np.ndarray, of_bin: np.ndarray,
                                 prior_mean: np.ndarray, mask: np.ndarray, codes: np.ndarray, empty_below: float) -> None:
    """``radarmap_plugins.likelihoods.contexts.count_false_alarms`` in whole-array numpy."""
    measured = of_bin >= 0
    empty = np.zeros(of_bin.shape, dtype=bool)
    empty[measured] = prior_mean[of_bin[measured]] < empty_below
    context = codes[empty]
    trials += np.bincount(context, minlength=len(CONTEXTS))
    false_alarms += np.bincount(context, weights=mask[empty], minlength=len(CONTEXTS))
