"""Exponential power noise: the square-law detected output of complex Gaussian noise."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy import stats

from radarmap import BuildContext


def exponential_fixed_pfa(threshold: np.ndarray, mean_power: float) -> np.ndarray:
    """False-alarm probability of a fixed threshold on exponential power, ``exp(-tau / mu)``.

    Parameters
    ----------
    threshold : ndarray
        Threshold(s) ``tau`` on linear power.
    mean_power : float
        Mean noise power ``mu``.
    """
    return stats.expon.sf(threshold, scale=mean_power)


class ExponentialNoise:
    """Noise power distributed ``p(x) = exp(-x / mu) / mu``.

    Power is already in the exponential domain, so whitening is the identity (CFAR detectors
    are invariant to the unknown scale ``mu``).
    """

    name: ClassVar[str] = "exponential"

    @dataclass(frozen=True)
    class Params:
        """No parameters: the scale is estimated by the detectors."""

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params

    def whiten(self, power: np.ndarray) -> np.ndarray:
        """Return ``power`` unchanged, shape (n_azimuths, n_bins)."""
        return power

    def sample(self, shape: tuple[int, ...], rng: np.random.Generator, mean_power: float = 1.0) -> np.ndarray:
        """Draw noise power of mean ``mean_power``."""
        return stats.expon.rvs(scale=mean_power, size=shape, random_state=rng)

    def fixed_pfa(self, threshold: np.ndarray, mean_power: float) -> np.ndarray:
        """False-alarm probability of a fixed threshold, see :func:`exponential_fixed_pfa`."""
        return exponential_fixed_pfa(threshold, mean_power)
