"""The per-bin passes of false alarms by context and of peaks only, compiled: rows in parallel.

Each is the whole-array numpy computation it replaced (``tests/reference/likelihoods.py``), bit
for bit: a context and a suppression are decisions, and a bin's rate is looked up, not computed.
"""

from __future__ import annotations

import numba
import numpy as np

CLEAR, SHADOW, NEAR = 0, 1, 2


@numba.njit(cache=True, nogil=True, parallel=True)
def context_codes(power, noise, mask, near_bins, strong_snr):
    """Every bin's context: NEAR in the first ``near_bins`` bins, SHADOW behind the azimuth's
    first detection of an SNR estimate ``power / noise - 1`` of at least ``strong_snr``, else CLEAR.

    Parameters
    ----------
    power, noise : ndarray of float, shape (n_azimuths, n_bins)
        ``noise`` may be a broadcast view.
    mask : ndarray of bool, shape (n_azimuths, n_bins)
    near_bins : int
    strong_snr : float

    Returns
    -------
    ndarray of int8, shape (n_azimuths, n_bins)
    """
    n_az, n_bins = power.shape
    codes = np.empty((n_az, n_bins), dtype=np.int8)
    for a in numba.prange(n_az):
        first = n_bins
        for b in range(n_bins):
            # an SNR of 0 where the noise estimate is 0, as the estimator takes it (snr_estimate)
            if mask[a, b] and noise[a, b] > 0.0 and power[a, b] / noise[a, b] - 1.0 >= strong_snr:
                first = b
                break
        for b in range(n_bins):
            codes[a, b] = NEAR if b < near_bins else (SHADOW if b > first else CLEAR)
    return codes


@numba.njit(cache=True, nogil=True, parallel=True)
def rates_of_bins(codes, mean, std):
    """Each bin's context's rate and its spread: ``mean[codes[a, b], b]``, ``std[codes[a, b], b]``.

    Parameters
    ----------
    codes : ndarray of int8, shape (n_azimuths, n_bins)
    mean, std : ndarray of float, shape (n_contexts, n_bins)

    Returns
    -------
    theta_fa, theta_fa_std : ndarray of float64, shape (n_azimuths, n_bins)
    """
    n_az, n_bins = codes.shape
    theta_fa, theta_fa_std = np.empty((n_az, n_bins)), np.empty((n_az, n_bins))
    for a in numba.prange(n_az):
        for b in range(n_bins):
            c = codes[a, b]
            theta_fa[a, b], theta_fa_std[a, b] = mean[c, b], std[c, b]
    return theta_fa, theta_fa_std


@numba.njit(cache=True, nogil=True, parallel=True)
def empty_bin_counts(of_bin, prior_mean, mask, codes, empty_below, n_contexts):
    """Per context, the bins whose cell the map believed empty (``prior_mean`` of their
    measurement below ``empty_below``) and the detections among them.

    Parameters
    ----------
    of_bin : ndarray of int32, shape (n_azimuths, n_bins)
        Each bin's measurement, -1 for none.
    prior_mean : ndarray of float, shape (n_measurements,)
    mask : ndarray of bool, shape (n_azimuths, n_bins)
    codes : ndarray of int8, shape (n_azimuths, n_bins)
        Contexts, in [0, n_contexts).
    empty_below : float
    n_contexts : int

    Returns
    -------
    trials, false_alarms : ndarray of int64, shape (n_contexts,)
    """
    n_az, n_bins = of_bin.shape
    per_row = np.zeros((n_az, 2, n_contexts), dtype=np.int64)      # integer counts: any order adds up the same
    for a in numba.prange(n_az):
        for b in range(n_bins):
            m = of_bin[a, b]
            if m >= 0 and prior_mean[m] < empty_below:
                per_row[a, 0, codes[a, b]] += 1
                per_row[a, 1, codes[a, b]] += mask[a, b]
    totals = per_row.sum(axis=0)
    return totals[0], totals[1]


@numba.njit(cache=True, nogil=True, parallel=True)
def suppressed_detections(power, mask, range_bins, azimuths):
    """The detected bins that a detected neighbour within ``range_bins`` along range and
    ``azimuths`` across (wrapping round) beats: stronger, or as strong and earlier in row-major
    order.

    Parameters
    ----------
    power : ndarray of float, shape (n_azimuths, n_bins)
    mask : ndarray of bool, shape (n_azimuths, n_bins)
    range_bins, azimuths : int
        >= 0.

    Returns
    -------
    ndarray of bool, shape (n_azimuths, n_bins)
    """
    n_az, n_bins = mask.shape
    out = np.zeros((n_az, n_bins), dtype=np.bool_)
    for a in numba.prange(n_az):
        for b in range(n_bins):
            if not mask[a, b]:
                continue
            own, here = power[a, b], a * n_bins + b
            beaten = False
            for da in range(-azimuths, azimuths + 1):
                r = (a + da) % n_az
                for dk in range(-range_bins, range_bins + 1):
                    k = b + dk
                    if (da == 0 and dk == 0) or k < 0 or k >= n_bins:
                        continue
                    other = power[r, k] if mask[r, k] else -np.inf
                    if other > own or (other == own and r * n_bins + k < here):
                        beaten = True
                        break
                if beaten:
                    break
            out[a, b] = beaten
    return out
