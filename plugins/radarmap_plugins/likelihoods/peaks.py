"""The spread of strong returns (method.md 11): only a return's peaks kept as detections.

A strong return covers several range bins and azimuths, and so marks several cells. With
``spread: peaks`` a detected bin counts only where it is the strongest detected bin of its
neighbourhood (``range_bins`` either side along range, ``azimuths`` either side across, the
azimuths wrapping round); the others are left out of the map, as neither a detection nor a miss.
The scan is taken as a whole revolution in order of azimuth (the estimator is not given the
azimuths): in a sector scan the first and last azimuths count as neighbours too.
"""

from __future__ import annotations

import numpy as np

from .context_kernels import suppressed_detections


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
    return suppressed_detections(np.asarray(power, dtype=float), np.asarray(mask, dtype=bool),
                                 int(range_bins), int(azimuths))
