"""The binary Bayes (log-odds) occupancy filter, the classical baseline (method.md 5.1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.special import expit, logit

from radarmap import BuildContext, CellMeasurements, OccupancyMap, ParameterError, check_range

from .binary_bayes_kernels import LOG_FLOOR, add_log_likelihood_ratios


def log_likelihood_ratio(detected: np.ndarray, theta_d: np.ndarray, theta_fa: np.ndarray) -> np.ndarray:
    """Log-odds increment of a decision: ``log(theta_d / theta_fa)`` on D, else
    ``log((1 - theta_d) / (1 - theta_fa))``, each logarithm at least :data:`LOG_FLOOR`.

    Parameters
    ----------
    detected : ndarray of bool, shape (n,)
        The decisions.
    theta_d, theta_fa : ndarray, shape (n,)
        Probabilities of detection given occupied and given empty, in (0, 1).

    Returns
    -------
    ndarray, shape (n,)
        Log-odds increments (natural log).
    """
    with np.errstate(divide="ignore"):
        hit = np.maximum(np.log(theta_d), LOG_FLOOR) - np.maximum(np.log(theta_fa), LOG_FLOOR)
        miss = np.maximum(np.log1p(-theta_d), LOG_FLOOR) - np.maximum(np.log1p(-theta_fa), LOG_FLOOR)
    return np.where(detected, hit, miss)


class BinaryBayesFilter:
    """Per-cell log-odds with deterministic likelihoods (the estimator's mean values).

    Log-odds are clamped after each update (OctoMap's bounds by default) so that a cell can
    change its mind; ``clamp_min: null`` and ``clamp_max: null`` switch clamping off. The
    reported variance is the Bernoulli variance ``p(1 - p)`` of the occupancy indicator: this
    filter has no notion of uncertainty in ``p`` itself.
    """

    name: ClassVar[str] = "binary_bayes"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        p_prior : float
            Prior probability of occupancy.
        clamp_min, clamp_max : float or None
            Bounds on the occupancy probability (OctoMap: 0.1192 and 0.971); None = no bound.
        """

        p_prior: float = 0.5
        clamp_min: float | None = 0.1192
        clamp_max: float | None = 0.971

        def __post_init__(self) -> None:
            check_range("p_prior", self.p_prior, low=0.0, high=1.0, low_open=True, high_open=True)
            for field in ("clamp_min", "clamp_max"):
                value = getattr(self, field)
                if value is not None:
                    check_range(field, value, low=0.0, high=1.0, low_open=True, high_open=True)
            if self.clamp_min is not None and self.clamp_min > self.p_prior:
                raise ParameterError("clamp_min", f"{self.clamp_min} is above p_prior {self.p_prior}")
            if self.clamp_max is not None and self.clamp_max < self.p_prior:
                raise ParameterError("clamp_max", f"{self.clamp_max} is below p_prior {self.p_prior}")

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params
        self.store = context.store
        self.cells = self.store.layers(self.name, log_odds=(np.float64, logit(params.p_prior)),
                                       observations=(np.int32, 0))
        self._low = -np.inf if params.clamp_min is None else logit(params.clamp_min)
        self._high = np.inf if params.clamp_max is None else logit(params.clamp_max)

    def update(self, measurements: CellMeasurements) -> None:
        """Add each observed cell's log-likelihood ratio, then clamp.

        Parameters
        ----------
        measurements : CellMeasurements
            One scan's decisions and mean likelihoods per observed cell, shape (n,) each, the
            cells distinct.

        Returns
        -------
        None
        """
        m = measurements
        theta_d, theta_fa = (np.broadcast_to(np.asarray(v, dtype=np.float64), m.cells.shape)
                             for v in (m.theta_d, m.theta_fa))
        add_log_likelihood_ratios(self.cells.log_odds, self.cells.observations, m.cells,
                                  np.broadcast_to(m.detected, m.cells.shape), theta_d, theta_fa,
                                  self._low, self._high)

    def mean_at(self, cells: np.ndarray) -> np.ndarray:
        """Current occupancy probability of the given flat cells.

        Parameters
        ----------
        cells : ndarray of int, shape (n,)
            Flat cell indices.

        Returns
        -------
        ndarray, shape (n,)
            In [0, 1].
        """
        return expit(self.cells.log_odds[cells])

    def map(self) -> OccupancyMap:
        """The map as it stands.

        Returns
        -------
        OccupancyMap
            ``mean``, the Bernoulli ``variance`` ``p (1 - p)`` and the ``log_odds`` layer, of the
            map's grid (the prior where no block is).
        """
        dense, prior = self.store.dense, self.params.p_prior
        log_odds = dense(self.cells.log_odds, logit(prior))
        mean = expit(log_odds)
        return OccupancyMap(
            spec=self.store.map_spec(),
            mean=mean,
            variance=mean * (1.0 - mean),
            observations=dense(self.cells.observations, 0),
            variance_meaning="Bernoulli variance p(1-p) of the occupancy indicator",
            layers={"log_odds": log_odds},
        )
