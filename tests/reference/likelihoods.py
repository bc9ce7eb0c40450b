"""References for ``radarmap_plugins.likelihoods.context_kernels``: the whole-array numpy
passes they replaced (false alarms by context, and a return's peaks only)."""

from __future__ import annotations

import numpy as np

from radarmap_plugins.likelihoods.contexts import CLEAR, NEAR, SHADOW


def context_of_bins_reference(power: np.ndarray, noise: np.ndarray, mask: np.ndarray, near_bins: int,
                              strong_snr: float) -> np.ndarray:
    """The context of every bin.

    Parameters
    ----------
    power : ndarray, shape (n_azimuths, n_bins)
        Whitened power, linear.
    noise : ndarray, broadcastable to ``power``
        The detector's noise estimate.
    mask : ndarray of bool, shape (n_azimuths, n_bins)
        Detections.
    near_bins : int
        Bins of the near context at the start of every azimuth.
    strong_snr : float
        SNR estimate (linear) of a detection that casts a shadow.

    Returns
    -------
    ndarray of int8, shape (n_azimuths, n_bins)
        :data:`CLEAR`, :data:`SHADOW` or :data:`NEAR` (near wins over shadow).
    """
    n_az, n_bins = power.shape
    rows, bins = np.nonzero(mask)
    snr = power[rows, bins] / np.broadcast_to(noise, power.shape)[rows, bins] - 1.0
    strong = snr >= strong_snr
    first = np.full(n_az, n_bins)
    np.minimum.at(first, rows[strong], bins[strong])
    codes = np.where(np.arange(n_bins) > first[:, None], SHADOW, CLEAR).astype(np.int8)
    codes[:, :near_bins] = NEAR
    return codes


def non_peaks_reference(power: np.ndarray, mask: np.ndarray, range_bins: int, azimuths: int) -> np.ndarray:
    """The detected bins that are not their neighbourhood's strongest detected bin.

    Parameters
    ----------
    power : ndarray, shape (n_azimuths, n_bins)
        Whitened power.
    mask : ndarray of bool, shape (n_azimuths, n_bins)
        Detections.
    range_bins, azimuths : int
        Half-widths of the neighbourhood, >= 0.

    Returns
    -------
    ndarray of bool, shape (n_azimuths, n_bins)
        True at the detected bins that a stronger detected neighbour suppresses (of equals, the
        first in row-major order is kept).
    """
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
