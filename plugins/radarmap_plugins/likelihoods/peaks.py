"""The spread of strong returns (method.md 11): only a return's peaks kept as detections.

A strong return covers several range bins and azimuths, and so marks several cells. With
``spread: peaks`` a detected bin counts only where it is the strongest detected bin of its
neighbourhood (``range_bins`` either side along range, ``azimuths`` either side across, the
azimuths wrapping round); the others are left out of the map, as neither a detection nor a miss.
"""

from __future__ import annotations

import numpy as np


def non_peaks(power: np.ndarray, mask: np.ndarray, range_bins: int, azimuths: int) -> np.ndarray:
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
