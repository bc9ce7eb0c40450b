"""Goodness of fit of a noise model to a region of data."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from scipy import stats


def goodness_of_fit(values: np.ndarray, distribution: stats.rv_continuous) -> dict[str, float]:
    """Kolmogorov-Smirnov distance between the data and a fitted distribution.

    The parameters were fitted to the same data, so the usual p-value does not apply (it would
    be too kind, Lilliefors); the distance ``ks`` is reported to compare models on one region.

    Parameters
    ----------
    values : ndarray
        The region's values, any shape.
    distribution : frozen scipy.stats distribution
        The model fitted to them.

    Returns
    -------
    dict
        ``ks`` (the largest distance between the empirical and the model CDF) and ``n``.
    """
    from scipy import stats
    values = np.asarray(values, dtype=float).ravel()
    result = stats.kstest(values, distribution.cdf)
    return {"ks": float(result.statistic), "n": int(values.size)}
