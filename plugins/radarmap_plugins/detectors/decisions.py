"""From a CFAR statistic to the noise estimate, the threshold and the decision of every bin,
in one pass (method.md 3 and 3.5), the same arithmetic as the whole-array numpy version in
``tests/reference/cfar.py`` bit for bit."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, parallel=True)
def _decide(power, noise, mean_of_statistic, scaled_factor, tested, floor, use_floor,
            threshold, mask, floored_per_row):
    n_az, n_bins = power.shape
    for a in numba.prange(n_az):
        floored = 0
        for k in range(n_bins):
            estimate = noise[a, k] / mean_of_statistic[k]
            if use_floor and estimate < floor:
                estimate = floor
                floored += tested[k]
            noise[a, k] = estimate
            limit = estimate * scaled_factor[k] if tested[k] else np.inf
            threshold[a, k] = limit
            mask[a, k] = power[a, k] > limit
        floored_per_row[a] = floored


def decide(power: np.ndarray, statistic: np.ndarray, mean_of_statistic: np.ndarray, factor: np.ndarray,
           tested: np.ndarray, floor: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Noise estimate, threshold and detections of every bin from the detector's statistic.

    Parameters
    ----------
    power : ndarray of float64, shape (n_azimuths, n_bins)
        Whitened power.
    statistic : ndarray of float64, shape (n_azimuths, n_bins)
        The detector's statistic (a mean, a ranked cell); overwritten by the noise estimate.
    mean_of_statistic : ndarray, shape (n_bins,)
        ``E[statistic] / mu`` in noise: divides the statistic into a noise-power estimate.
    factor : ndarray, shape (n_bins,)
        Threshold factor of every bin (the multiplier of the statistic).
    tested : ndarray of bool, shape (n_bins,)
        Bins with enough reference cells; the others get an infinite threshold.
    floor : float or None
        Lower bound on the noise estimate, in whitened power; None for none.

    Returns
    -------
    noise : ndarray of float64, shape (n_azimuths, n_bins)
        ``max(statistic / mean_of_statistic, floor)`` (``statistic``'s buffer).
    threshold : ndarray of float64, shape (n_azimuths, n_bins)
        ``noise * (factor * mean_of_statistic)``, inf where not tested.
    mask : ndarray of bool, shape (n_azimuths, n_bins)
        ``power > threshold``.
    n_floored : int
        Tested bins raised to the floor.
    """
    n_az = power.shape[0]
    threshold = np.empty(power.shape)
    mask = np.empty(power.shape, dtype=bool)
    floored = np.empty(n_az, dtype=np.int64)
    mean_of_statistic = np.ascontiguousarray(mean_of_statistic, dtype=np.float64)
    _decide(np.ascontiguousarray(power, dtype=np.float64), statistic, mean_of_statistic,
            np.ascontiguousarray(factor * mean_of_statistic, dtype=np.float64),
            np.ascontiguousarray(tested, dtype=np.bool_), 0.0 if floor is None else float(floor),
            floor is not None, threshold, mask, floored)
    return statistic, threshold, mask, int(floored.sum())
