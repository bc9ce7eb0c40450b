"""Reference for the moment filter's kernel (``radarmap_plugins.filters.moment_kernels``)."""

from __future__ import annotations

import numpy as np

from radarmap import CellMeasurements
from radarmap_plugins.filters.moment import (
    TINY,
    MomentFilter,
    log_moments_beta,
    log_moments_gaussian,
    truncated_mean,
    truncated_variance,
)


def moment_update_reference(filt: MomentFilter, measurements: CellMeasurements) -> None:
    """:meth:`MomentFilter.update` in numpy, from the functions of
    :mod:`radarmap_plugins.filters.moment`: adds one scan's terms to ``filt``'s sums in place.

    Parameters
    ----------
    filt : MomentFilter
    measurements : CellMeasurements
        Distinct cells, shape (n,) each.
    """
    m = measurements
    cells, hit = m.cells, m.detected
    td = np.broadcast_to(m.theta_d, cells.shape)
    td_std = np.broadcast_to(m.theta_d_std, cells.shape)
    tf, tf_std = np.broadcast_to(m.theta_fa, cells.shape), np.broadcast_to(m.theta_fa_std, cells.shape)
    # L1 = X with X = theta_d on a detection, 1 - theta_d on a miss; L0 = Y likewise
    expected_d = truncated_mean(td, td_std)
    td_var = truncated_variance(td, td_std)
    x_mean = np.where(hit, expected_d, 1.0 - expected_d)
    y_mean = np.where(hit, tf, 1.0 - tf)
    # exact: the Bayes update with the mean likelihoods
    filt.cells.log_odds[cells] += np.log(np.maximum(x_mean, TINY)) - np.log(np.maximum(y_mean, TINY))
    x_occ = log_moments_gaussian(x_mean, td_var, tilted=True)
    x_emp = log_moments_gaussian(x_mean, td_var, tilted=False)
    y_occ = log_moments_beta(y_mean, tf_std, tilted=False)
    y_emp = log_moments_beta(y_mean, tf_std, tilted=True)
    filt.cells.mean_occupied[cells] += x_occ[0] - y_occ[0]
    filt.cells.var_occupied[cells] += x_occ[1] + y_occ[1]
    filt.cells.mean_empty[cells] += x_emp[0] - y_emp[0]
    filt.cells.var_empty[cells] += x_emp[1] + y_emp[1]
    filt.cells.observations[cells] += 1
