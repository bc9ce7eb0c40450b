"""References for the CFAR windows and curves (``radarmap_plugins.detectors``)."""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.special import gammaln, logsumexp


def half_window_sums_reference(power: np.ndarray, n_train: int, n_guard: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~radarmap_plugins.detectors.windows.half_window_sums` by cumulative sums (exact on
    moderate dynamic range).

    Parameters
    ----------
    power : ndarray, shape (n_azimuths, n_bins)
    n_train, n_guard : int

    Returns
    -------
    leading, lagging : ndarray, shape (n_azimuths, n_bins)
    """
    n_bins = power.shape[1]
    c = np.concatenate([np.zeros((power.shape[0], 1)), np.cumsum(power, axis=1)], axis=1)
    k = np.arange(n_bins)
    lead = c[:, np.maximum(k - n_guard, 0)] - c[:, np.maximum(k - n_guard - n_train, 0)]
    lag = c[:, np.minimum(k + n_guard + n_train + 1, n_bins)] - c[:, np.minimum(k + n_guard + 1, n_bins)]
    return lead, lag


def ordered_statistic_reference(power: np.ndarray, n_train: int, n_guard: int, rank_index: np.ndarray) -> np.ndarray:
    """:func:`~radarmap_plugins.detectors.windows.ordered_statistic` by sorting every window
    (NaN-padded at the ends).

    Parameters
    ----------
    power : ndarray, shape (n_azimuths, n_bins)
    n_train, n_guard : int
    rank_index : ndarray of int, shape (n_bins,)

    Returns
    -------
    ndarray, shape (n_azimuths, n_bins)
    """
    n_az, n_bins = power.shape
    pad = n_guard + n_train
    padded = np.pad(power.astype(float), ((0, 0), (pad, pad)), constant_values=np.nan)
    windows = sliding_window_view(padded, 2 * pad + 1, axis=1)
    reference = np.concatenate([windows[..., :n_train], windows[..., n_train + 2 * n_guard + 1:]], axis=-1)
    ordered = np.sort(reference, axis=-1)          # NaN (missing cells) sort last
    return np.take_along_axis(ordered, np.broadcast_to(rank_index, (n_az, n_bins))[..., None], axis=-1)[..., 0]


def log_so_term_reference(factor: np.ndarray, n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """``cfar_theory._log_so_term`` term by term in log space.

    Parameters
    ----------
    factor : ndarray
        Threshold factor on the half-window mean.
    n1, n2 : ndarray
        Half-window sizes, ``n1 > 0``; all three broadcast.

    Returns
    -------
    ndarray, the broadcast shape
        ``log E[exp(-factor U) 1{U < V}]``; -inf where ``n2`` is 0.
    """
    factor, n1, n2 = np.broadcast_arrays(np.asarray(factor, float), np.asarray(n1, float), np.asarray(n2, float))
    a = n2 / n1
    base = np.log1p(factor / n1 + a)
    terms = []
    for i in range(int(n2.max(initial=0))):
        log_term = gammaln(n1 + i) - gammaln(i + 1) - gammaln(n1) + i * np.log(a) - (n1 + i) * base
        terms.append(np.where(i < n2, log_term, -np.inf))
    return logsumexp(np.stack(terms), axis=0) if terms else np.full(factor.shape, -np.inf)


def detect_reference(detector, power: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """A CFAR detector's decisions by whole-array numpy over the two-half window sums and the
    sorted-window ordered statistic (the arithmetic the fused kernels must repeat bit for bit).

    Returns
    -------
    mask, threshold, noise_estimate : ndarray, shape (n_azimuths, n_bins)
    n_floored : int
    """
    from radarmap_plugins.detectors.windows import half_window_sums, ordered_statistic

    g = detector.geometry(power.shape[1])
    p = detector.params
    if detector.name == "os":
        noise = ordered_statistic(power, p.n_train, p.n_guard, g.rank_index)
    else:
        leading, lagging = half_window_sums(power, p.n_train, p.n_guard)
        if detector.name == "ca":
            noise = (leading + lagging) / np.maximum(g.n_reference, 1)
        else:
            lead_mean = leading / np.maximum(g.leading, 1)
            lag_mean = lagging / np.maximum(g.lagging, 1)
            pick = np.maximum if detector.name == "go" else np.minimum
            noise = np.where(g.leading == 0, lag_mean,
                             np.where(g.lagging == 0, lead_mean, pick(lead_mean, lag_mean)))
    noise /= g.mean_of_statistic
    floor = detector._floor(power)
    n_floored = 0
    if floor is not None:
        low = noise < floor
        n_floored = int(np.count_nonzero(low & g.tested))
        noise[low] = floor
    threshold = noise * (g.factor * g.mean_of_statistic)
    threshold[:, ~g.tested] = np.inf
    return power > threshold, threshold, noise, n_floored
