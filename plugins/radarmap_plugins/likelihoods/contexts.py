"""False alarms by context (method.md 11): one learned ``theta_fa`` per kind of place a bin is in.

Real false detections are mostly not noise: multipath ghosts behind strong reflectors, the
spread of strong returns, clutter near the sensor. Each bin is given a context, and each
context's rate is a Beta-binomial count of the detections among the bins that lie in cells the
map believes empty (``adapt_pfa``'s count, one per context), from the same prior around the
detector's design Pfa:

- ``near``: the first ``near_bins`` bins of every azimuth;
- ``shadow``: bins behind (not at) the first detection of an azimuth at least ``strong_snr``
  strong (whitened SNR estimate, linear);
- ``clear``: every other bin.
"""

from __future__ import annotations

import numpy as np

from .context_kernels import CLEAR, NEAR, SHADOW, context_codes, empty_bin_counts

CONTEXTS = ("clear", "shadow", "near")            # in the order of their codes


def context_of_bins(power: np.ndarray, noise: np.ndarray, mask: np.ndarray, near_bins: int,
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
    power = np.asarray(power, dtype=float)
    return context_codes(power, np.broadcast_to(np.asarray(noise, dtype=float), power.shape),
                         np.asarray(mask, dtype=bool), int(near_bins), float(strong_snr))


def count_false_alarms(false_alarms: np.ndarray, trials: np.ndarray, of_bin: np.ndarray, prior_mean: np.ndarray,
                       mask: np.ndarray, codes: np.ndarray, empty_below: float) -> None:
    """Add one scan's bins in cells believed empty (mean below ``empty_below``) to the counts.

    Parameters
    ----------
    false_alarms, trials : ndarray of float, shape (n_contexts,)
        The counts so far, added to in place.
    of_bin : ndarray of int32, shape (n_azimuths, n_bins)
        Each bin's measurement (``CellMeasurements.of_bin``), -1 for none.
    prior_mean : ndarray, shape (n_measurements,)
        The measurements' cells' occupancy before the scan.
    mask : ndarray of bool, shape (n_azimuths, n_bins)
    codes : ndarray of int8, shape (n_azimuths, n_bins)
        From :func:`context_of_bins`.
    empty_below : float
    """
    counted, detected = empty_bin_counts(of_bin, np.asarray(prior_mean, dtype=float), mask, codes, float(empty_below),
                                         len(CONTEXTS))
    trials += counted
    false_alarms += detected


def context_rates(false_alarms: np.ndarray, trials: np.ndarray, pfa: np.ndarray,
                  std: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each context's posterior mean and standard deviation of ``theta_fa``.

    Parameters
    ----------
    false_alarms, trials : ndarray, shape (n_contexts,)
    pfa, std : ndarray, shape (...)
        The prior Beta's mean (the design Pfa) and standard deviation, > 0.

    Returns
    -------
    mean, std : ndarray, shape (n_contexts, ...)
    """
    pfa, std = np.asarray(pfa, dtype=float), np.asarray(std, dtype=float)
    common = pfa * (1.0 - pfa) / std**2 - 1.0
    shape = (len(CONTEXTS),) + (1,) * pfa.ndim
    fa, n = np.reshape(false_alarms, shape), np.reshape(trials, shape)
    a, b = pfa * common + fa, (1.0 - pfa) * common + n - fa
    return a / (a + b), np.sqrt(a * b / ((a + b) ** 2 * (a + b + 1.0)))
