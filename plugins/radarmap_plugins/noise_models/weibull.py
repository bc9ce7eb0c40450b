"""Weibull envelope clutter: ``p(x) = (c/b)(x/b)^(c-1) exp(-(x/b)^c)``; ``x^c`` is exponential."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, TYPE_CHECKING

import numpy as np

from radarmap import BuildContext, DataError, ParameterError, check_range

from .fit import goodness_of_fit

if TYPE_CHECKING:
    from scipy import stats

#: The shape is fitted on at most this many values of a scan, taken evenly.
FIT_SAMPLE = 20_000
#: Fewer positive values than this in the fit's range fit no shape
MIN_FIT_VALUES = 10


def fit_shape(values: np.ndarray) -> tuple[float, float]:
    """Maximum-likelihood shape and scale of a Weibull with location 0 (``weibull_min.fit``).

    Zeros (clipped values) have no likelihood under a Weibull and are left out.

    Parameters
    ----------
    values : ndarray, any shape
        Envelope (or power) values, linear (not dB); at most :data:`FIT_SAMPLE` of the positive
        ones, taken evenly, are used.

    Returns
    -------
    shape : float
        Weibull shape ``c``, dimensionless.
    scale : float
        Weibull scale ``b``, in the units of ``values``.
    """
    from scipy import stats
    values = np.asarray(values, dtype=float).ravel()
    values = values[values > 0]
    if values.size < MIN_FIT_VALUES:
        raise DataError(f"noise_model: {values.size} positive values in the fit's range; the Weibull shape needs "
                        f"at least {MIN_FIT_VALUES} (a scan of zeros there?)")
    if values.size > FIT_SAMPLE:
        values = values[:: values.size // FIT_SAMPLE]
    shape, _, scale = stats.weibull_min.fit(values, floc=0.0)
    return float(shape), float(scale)


class WeibullNoise:
    """The scan holds a Weibull-distributed quantity of shape ``c``; whitening is ``x^c``.

    With ``shape`` given the transform is exactly CFAR (Rayleigh is ``c = 2`` on the envelope,
    exponential ``c = 1`` on power). With ``shape: null`` it is fitted by maximum likelihood on
    every scan, from the bins between ``fit_min_range_m`` and ``fit_max_range_m`` (target-free
    range, ideally); the fitted values are reported in ``run.json``.
    """

    name: ClassVar[str] = "weibull"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        shape : float or None
            Weibull shape ``c``; None fits it per scan.
        fit_min_range_m : float
        fit_max_range_m : float or None
            Range window of the per-scan fit (bin centres inside it are used); None: no upper
            limit (a config cannot write infinity).
        """

        shape: float | None = 2.0
        fit_min_range_m: float = 0.0
        fit_max_range_m: float | None = None

        def __post_init__(self) -> None:
            if self.shape is not None:
                check_range("shape", self.shape, low=0.05, high=20.0)
            check_range("fit_min_range_m", self.fit_min_range_m, low=0.0)
            if self.fit_max_range_m is not None and not self.fit_max_range_m > self.fit_min_range_m:
                raise ParameterError("fit_max_range_m", f"must be above fit_min_range_m ({self.fit_min_range_m})")

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params
        self.fitted_shapes: list[float] = []

    def shape_for(self, values: np.ndarray) -> float:
        """The shape to use for ``values``: the configured one, or a fit.

        Parameters
        ----------
        values : ndarray, any shape
            Values of the measured quantity, linear (not dB).

        Returns
        -------
        float
            Weibull shape ``c``.
        """
        if self.params.shape is not None:
            return self.params.shape
        return fit_shape(values)[0]

    def whiten(self, values: np.ndarray, ranges_m: np.ndarray) -> np.ndarray:
        """``x^c``, shape (n_azimuths, n_bins); fits ``c`` on the fit window first when it is not given.

        Parameters
        ----------
        values : ndarray, shape (n_azimuths, n_bins)
            The scan's values of the measured quantity, linear (not dB), >= 0.
        ranges_m : ndarray, shape (n_bins,)
            Bin centre ranges in metres.

        Returns
        -------
        ndarray, shape (n_azimuths, n_bins)
            Exponential power ``x^c``.

        Raises
        ------
        DataError
            If the shape is fitted and no bin lies in the fit window.
        """
        shape = self.params.shape
        if shape is None:
            highest = math.inf if self.params.fit_max_range_m is None else self.params.fit_max_range_m
            keep = (ranges_m >= self.params.fit_min_range_m) & (ranges_m <= highest)
            if not keep.any():
                raise DataError(f"noise_model: no bin lies between fit_min_range_m {self.params.fit_min_range_m} "
                                f"and fit_max_range_m {self.params.fit_max_range_m}; the scan reaches "
                                f"{ranges_m[-1]:.1f} m")
            shape = fit_shape(values[..., keep])[0]
            self.fitted_shapes.append(shape)
        return np.power(values, shape)

    def distribution(self, values: np.ndarray) -> stats.rv_continuous:
        """The fitted Weibull (shape as configured, or fitted too).

        Parameters
        ----------
        values : ndarray, any shape
            Values of the measured quantity, linear (not dB).

        Returns
        -------
        frozen scipy.stats distribution
            ``weibull_min(c, scale=b)``.
        """
        from scipy import stats
        if self.params.shape is None:
            shape, scale = fit_shape(values)
        else:
            shape = self.params.shape
            positive = np.asarray(values, dtype=float)
            scale = float(np.mean(positive**shape)) ** (1.0 / shape)
        return stats.weibull_min(shape, scale=scale)

    def sample(self, shape: tuple[int, ...], rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
        """Draw clutter of the configured shape (2 if fitted) and scale ``b``.

        Parameters
        ----------
        shape : tuple of int
            Shape of the sample.
        rng : numpy.random.Generator
        scale : float
            Weibull scale ``b``, > 0.

        Returns
        -------
        ndarray, shape ``shape``
            Values of the measured quantity, linear (not dB).
        """
        from scipy import stats
        c = self.params.shape if self.params.shape is not None else 2.0
        return stats.weibull_min(c, scale=scale).rvs(size=shape, random_state=rng)

    def fixed_pfa(self, threshold: np.ndarray, scale: float) -> np.ndarray:
        """False-alarm probability of a fixed threshold, ``exp(-(t / b)^c)``.

        Parameters
        ----------
        threshold : ndarray, any shape
            Threshold ``t`` on the measured quantity, linear (not dB).
        scale : float
            Weibull scale ``b``, > 0.

        Returns
        -------
        ndarray, shape of ``threshold``
            Probability, in [0, 1].
        """
        from scipy import stats
        c = self.params.shape if self.params.shape is not None else 2.0
        return stats.weibull_min(c, scale=scale).sf(threshold)

    def goodness_of_fit(self, values: np.ndarray) -> dict[str, float]:
        """Kolmogorov-Smirnov statistic of ``values`` against the fitted model, and the shape.

        Parameters
        ----------
        values : ndarray, any shape
            A region's values of the measured quantity, linear (not dB).

        Returns
        -------
        dict
            ``ks`` and ``n``, as :func:`.fit.goodness_of_fit` gives them, and ``shape``.
        """
        distribution = self.distribution(values)
        return {**goodness_of_fit(values, distribution), "shape": float(distribution.args[0])}

    def report(self) -> dict[str, object]:
        """The shapes fitted per scan (empty with a configured shape).

        Returns
        -------
        dict
            ``shape`` (the configured one) when none was fitted; otherwise the mean, least and
            largest fitted shape and the list of them per scan (5 decimals).
        """
        if not self.fitted_shapes:
            return {"shape": self.params.shape}
        fitted = np.asarray(self.fitted_shapes)
        return {"shape_fitted_mean": float(fitted.mean()), "shape_fitted_min": float(fitted.min()),
                "shape_fitted_max": float(fitted.max()), "shape_fitted_per_scan": fitted.round(5).tolist()}
