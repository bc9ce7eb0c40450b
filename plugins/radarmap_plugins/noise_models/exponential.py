"""Exponential power noise: the square-law detected output of complex Gaussian noise."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, TYPE_CHECKING

import numpy as np

from radarmap import BuildContext

from .fit import goodness_of_fit

if TYPE_CHECKING:
    from scipy import stats


class ExponentialNoise:
    """Noise power distributed ``p(x) = exp(-x / mu) / mu``; the scan holds power.

    Power is already in the exponential domain, so whitening is the identity (CFAR detectors
    are invariant to the unknown scale ``mu``).
    """

    name: ClassVar[str] = "exponential"

    @dataclass(frozen=True)
    class Params:
        """No parameters: the scale is what the detectors estimate."""

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params

    def whiten(self, power: np.ndarray, ranges_m: np.ndarray | None = None) -> np.ndarray:
        """Return ``power`` unchanged.

        Parameters
        ----------
        power : ndarray, shape (n_azimuths, n_bins)
            The scan's power, linear (not dB).
        ranges_m : ndarray, shape (n_bins,), or None
            Bin centre ranges in metres (unused).

        Returns
        -------
        ndarray, shape (n_azimuths, n_bins)
            ``power`` itself (not a copy).
        """
        return power

    def distribution(self, values: np.ndarray) -> stats.rv_continuous:
        """The maximum-likelihood fit to ``values``: ``expon(scale=mean)``.

        Parameters
        ----------
        values : ndarray, any shape
            Power, linear (not dB).

        Returns
        -------
        frozen scipy.stats distribution
        """
        from scipy import stats
        return stats.expon(scale=float(np.mean(values)))

    def sample(self, shape: tuple[int, ...], rng: np.random.Generator, mean_power: float = 1.0) -> np.ndarray:
        """Draw noise power of mean ``mean_power``.

        Parameters
        ----------
        shape : tuple of int
            Shape of the sample.
        rng : numpy.random.Generator
        mean_power : float
            Mean power ``mu``, > 0.

        Returns
        -------
        ndarray, shape ``shape``
            Power, linear (not dB).
        """
        from scipy import stats
        return stats.expon(scale=mean_power).rvs(size=shape, random_state=rng)

    def fixed_pfa(self, threshold: np.ndarray, mean_power: float) -> np.ndarray:
        """False-alarm probability of a fixed threshold on power, ``exp(-tau / mu)``.

        Parameters
        ----------
        threshold : ndarray, any shape
            Threshold ``tau`` on power, linear (not dB).
        mean_power : float
            Mean noise power ``mu``, > 0.

        Returns
        -------
        ndarray, shape of ``threshold``
            Probability, in [0, 1].
        """
        from scipy import stats
        return stats.expon(scale=mean_power).sf(threshold)

    def goodness_of_fit(self, values: np.ndarray) -> dict[str, float]:
        """Kolmogorov-Smirnov statistic of ``values`` against the fitted model.

        Parameters
        ----------
        values : ndarray, any shape
            A region's power, linear (not dB).

        Returns
        -------
        dict
            ``ks`` and ``n``, as :func:`.fit.goodness_of_fit` gives them.
        """
        return goodness_of_fit(values, self.distribution(values))
