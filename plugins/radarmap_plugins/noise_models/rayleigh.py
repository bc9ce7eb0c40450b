"""Rayleigh envelope noise: the envelope of complex Gaussian noise, whose square is exponential."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy import stats

from radarmap import BuildContext

from .fit import goodness_of_fit


def rayleigh(mean_square: float) -> stats.rv_continuous:
    """The Rayleigh distribution with ``E[r^2] = mean_square``: ``p(r) = (2r/mu) exp(-r^2/mu)``."""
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
        """``r^2``, shape (n_azimuths, n_bins)."""
        return np.square(envelope)

    def distribution(self, values: np.ndarray) -> stats.rv_continuous:
        """The maximum-likelihood fit: ``mu = mean(r^2)``."""
        return rayleigh(float(np.mean(np.square(values))))

    def sample(self, shape: tuple[int, ...], rng: np.random.Generator, mean_power: float = 1.0) -> np.ndarray:
        """Draw envelopes with ``E[r^2] = mean_power``."""
        return rayleigh(mean_power).rvs(size=shape, random_state=rng)

    def fixed_pfa(self, threshold: np.ndarray, mean_power: float) -> np.ndarray:
        """False-alarm probability of a threshold ``t`` on the envelope, ``exp(-t^2 / mu)``."""
        return rayleigh(mean_power).sf(threshold)

    def goodness_of_fit(self, values: np.ndarray) -> dict[str, float]:
        """Kolmogorov-Smirnov statistic of ``values`` against the fitted model."""
        return goodness_of_fit(values, self.distribution(values))
