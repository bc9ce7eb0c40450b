"""The swerling1 estimator in one pass over the scan, on tabulated detection curves.

Per bin, in the order :class:`~radarmap_plugins.likelihoods.swerling1.Swerling1Likelihood`'s
whole-array path computes them: the SNR estimate ``max(s / mu_hat - 1, 0)`` (bit for bit),
``theta_d = Pd(S_hat)`` and its spread ``|dPd/dS| (1 + S_hat) sqrt(1 + c_mu) = |dPd/du| sqrt(1 + c_mu)``
from the tables (within 1e-9 of the detector's formula), the prior's values for missed bins in
the snr_prior mode, and the shadow behind the first strong detection of each azimuth.
"""

from __future__ import annotations

import numba
import numpy as np

from radarmap_plugins.detectors.curves import PdTable, hermite


@numba.njit(cache=True, nogil=True, parallel=True)
def _estimate_rows(power, noise, mask, tested, window_of_bin, pd, pd_du, pd_du2, step, spread,
                   use_prior, prior_pd, prior_std, use_shadow, strong, theta_d, theta_d_std, informative):
    inverse = 1.0 / step
    n_az, n_bins = power.shape
    for a in numba.prange(n_az):
        behind_strong = False
        for k in range(n_bins):
            detected = mask[a, k]
            usable = tested[k]
            # the SNR only where it is used: most bins are misses, which take the prior's values;
            # none where the noise estimate is 0 (a scan of zeros, no floor): 0/0 would be NaN
            mu = noise[a, k]
            snr = max(power[a, k] / mu - 1.0, 0.0) if (detected or not use_prior) and mu > 0.0 else 0.0
            if usable and use_prior and not detected:
                value, std = prior_pd[k], prior_std[k]
                if behind_strong:
                    usable = False
            elif usable:
                u = np.log1p(snr)
                w = window_of_bin[k]
                value = hermite(pd, pd_du, w, u, inverse, step)
                std = abs(hermite(pd_du, pd_du2, w, u, inverse, step)) * spread[k]
            else:
                value, std = 0.0, 0.0
            theta_d[a, k] = min(max(value, 0.0), 1.0)
            theta_d_std[a, k] = std
            informative[a, k] = usable
            if use_shadow and detected and snr >= strong:
                behind_strong = True


def estimate_rows(power: np.ndarray, noise: np.ndarray, mask: np.ndarray, tested: np.ndarray, table: PdTable,
                  relative_variance: np.ndarray, prior: tuple[np.ndarray, np.ndarray] | None,
                  strong_snr: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """theta_d, its standard deviation and the informative bins of a scan.

    Parameters
    ----------
    power, noise : ndarray of float64, shape (n_azimuths, n_bins)
        Whitened power and the detector's noise estimate.
    mask : ndarray of bool, shape (n_azimuths, n_bins)
        Detections.
    tested : ndarray of bool, shape (n_bins,)
    table : PdTable
        The detector's tabulated curves for these bins.
    relative_variance : ndarray, shape (n_bins,)
        ``c_mu`` of every bin's noise estimate.
    prior : (pd, std) of ndarrays of shape (n_bins,), or None
        snr_prior mode: theta_d and its spread for missed bins.
    strong_snr : float or None
        snr_prior mode: missed bins behind (not at) the first detection of at least this
        SNR (linear) on their azimuth are not informative; None: no shadow.

    Returns
    -------
    theta_d, theta_d_std : ndarray of float64, shape (n_azimuths, n_bins)
    informative : ndarray of bool, shape (n_azimuths, n_bins)
    """
    shape = power.shape
    theta_d, theta_d_std = np.empty(shape), np.empty(shape)
    informative = np.empty(shape, dtype=np.bool_)
    spread = np.ascontiguousarray(np.broadcast_to(np.sqrt(1.0 + np.asarray(relative_variance, dtype=float)),
                                                  (shape[1],)))
    prior_pd, prior_std = (np.zeros(shape[1]), np.zeros(shape[1])) if prior is None else (
        np.ascontiguousarray(np.broadcast_to(prior[0], (shape[1],)), dtype=np.float64),
        np.ascontiguousarray(np.broadcast_to(prior[1], (shape[1],)), dtype=np.float64))
    _estimate_rows(np.ascontiguousarray(power, dtype=np.float64), np.ascontiguousarray(noise, dtype=np.float64),
                   np.ascontiguousarray(mask), np.ascontiguousarray(tested, dtype=np.bool_), table.window_of_bin,
                   table.pd, table.pd_du, table.pd_du2, table.u_step, spread, prior is not None, prior_pd,
                   prior_std, strong_snr is not None, np.inf if strong_snr is None else float(strong_snr),
                   theta_d, theta_d_std, informative)
    return theta_d, theta_d_std, informative
