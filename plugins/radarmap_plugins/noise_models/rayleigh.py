"""Rayleigh envelope noise: the envelope of complex Gaussian noise, whose square is exponential."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, TYPE_CHECKING

import numpy as np

from radarmap import BuildContext

from .fit import goodness_of_fit

if TYPE_CHECKING:
    from scipy import stats


def rayleigh(mean_square: float) -> stats.rv_continuous:
    """The Rayleigh distribution with ``E[r^2] = mean_square``: ``p(r) = (2r/mu) exp(-r^2/mu)``.

    Parameters
    ----------
    mean_square : float
        ``mu = E[r^2]``, the mean power, > 0.

    Returns
    -------
    frozen scipy.stats distribution
        Of the envelope ``r``.
    """
    from scipy import stats
    return stats.rayleigh(scale=math.sqrt(mean_square / 2.0))


class RayleighNoise:
    """The scan holds the envelope ``r``; whitening squares it to exponential power ``r^2``."""

    name: ClassVar[str] = "rayleigh"

    @dataclass(frozen=True)
    class Params:
        """No parameters: the scale is what the detectors estimate."""

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params

    def whiten(self, envelope: np.ndarray, ranges_m: np.ndarray | None = None) -> np.ndarray:
        """``r^2``.

        Parameters
        ----------
        envelope : ndarray, shape (n_azimuths, n_bins)
            The scan's envelope ``r``, linear (not dB).
        ranges_m : ndarray, shape (n_bins,), or None
            Bin centre ranges in metres (unused).

        Returns
        -------
        ndarray, shape (n_azimuths, n_bins)
            Exponential power.
        """
        return np.square(envelope)

    def distribution(self, values: np.ndarray) -> stats.rv_continuous:
        """The maximum-likelihood fit: ``mu = mean(r^2)``.

        Parameters
        ----------
        values : ndarray, any shape
            Envelopes, linear (not dB).

        Returns
        -------
        frozen scipy.stats distribution
            Of the envelope.
        """
        return rayleigh(float(np.mean(np.square(values))))

    def sample(self, shape: tuple[int, ...], rng: np.random.Generator, mean_power: float = 1.0) -> np.ndarray:
        """Draw envelopes with ``E[r^2] = mean_power``.

        Parameters
        ----------
        shape : tuple of int
            Shape of the sample.
        rng : numpy.random.Generator
        mean_power : float
            ``E[r^2]``, > 0.

        Returns
        -------
        ndarray, shape ``shape``
            Envelopes, linear (not dB).
        """
        return rayleigh(mean_power).rvs(size=shape, random_state=rng)

    def fixed_pfa(self, threshold: np.ndarray, mean_power: float) -> np.ndarray:
        """False-alarm probability of a threshold ``t`` on the envelope, ``exp(-t^2 / mu)``.

        Parameters
        ----------
        threshold : ndarray, any shape
            Threshold ``t`` on the envelope, linear (not dB).
        mean_power : float
            ``mu = E[r^2]``, > 0.

        Returns
        -------
        ndarray, shape of ``threshold``
            Probability, in [0, 1].
        """
        return rayleigh(mean_power).sf(threshold)

    def goodness_of_fit(self, values: np.ndarray) -> dict[str, float]:
        """Kolmogorov-Smirnov statistic of ``values`` against the fitted model.

        Parameters
        ----------
        values : ndarray, any shape
            A region's envelopes, linear (not dB).

        Returns
        -------
        dict
            ``ks`` and ``n``, as :func:`.fit.goodness_of_fit` gives them.
        """
        return goodness_of_fit(values, self.distribution(values))
