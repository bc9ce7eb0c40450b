"""The moment filter: the particle filter's exact posterior mean, and its variance, in closed form.

Because the likelihood draws are independent from update to update, the posterior probability
of occupancy after decisions ``z_1..t`` is the Bayes update with the *mean* likelihoods
``E[L1]``, ``E[L0]`` (method.md 5.2's note): the filter keeps that log-odds exactly.

The particle filter's variance is the spread, over the posterior of the likelihood draws, of
``P(occupied | z, theta) = sigma(l0 + sum_t r_t)`` with ``r_t = log(L1_t / L0_t)``. That posterior
is a mixture: with probability ``P(occupied | z)`` the draws are independent, each tilted by
``L1`` (``theta_d`` reweighted by the likelihood of the decision under occupancy), and otherwise
each tilted by ``L0``. Under each component the log-odds is a sum of independent terms, so the
filter keeps, per cell, the sums of the terms' tilted means and variances, and at ``map()``
time treats each component's log-odds as Gaussian. Per update that is a handful of flops per
cell: the cost of a log-odds filter.

Approximations, beside the Gaussian log-odds: the moments of ``log(theta_d)`` from a fourth-order
series around the truncated Gaussian's mean and variance; ``theta_fa``'s Beta moments are exact
(digamma, trigamma).

The update runs as one numba pass (:mod:`.moment_kernels`); the functions below are the same
formulas in numpy, from which the tests' reference update (``tests/reference/moment.py``) is
built.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy import special

from radarmap import BuildContext, CellMeasurements, OccupancyMap

from .moment_kernels import moment_update, sigmoid_moments_compiled

TINY = 1e-12
HERMITE_NODES = 24


def truncated_mean(mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Mean of a Gaussian truncated to [0, 1] (``mean`` itself where ``std`` is 0):
    ``m + s (phi(a) - phi(b)) / (Phi(b) - Phi(a))`` with ``a = -m/s``, ``b = (1 - m)/s``; for
    ``m`` in [0, 1] the interval holds the mode, so the ratio is well conditioned.

    Parameters
    ----------
    mean : ndarray
        Mean of the Gaussian before truncation, clipped to [0, 1].
    std : ndarray
        Its standard deviation, >= 0; broadcastable against ``mean``.

    Returns
    -------
    ndarray, the broadcast shape of ``mean`` and ``std``
        The truncated distribution's mean, in [0, 1].
    """
    mean, std = np.broadcast_arrays(np.clip(np.asarray(mean, float), 0.0, 1.0), np.asarray(std, float))
    safe = np.where(std > 0, std, 1.0)
    a, b = -mean / safe, (1.0 - mean) / safe
    mass = special.ndtr(b) - special.ndtr(a)
    density = np.exp(-0.5 * a * a) - np.exp(-0.5 * b * b)
    value = mean + safe * density / (np.sqrt(2.0 * np.pi) * np.maximum(mass, TINY))
    return np.where(std > 0, value, mean)


def truncated_variance(mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Variance of a Gaussian truncated to [0, 1] (0 where ``std`` is 0).

    Parameters
    ----------
    mean : ndarray
        Mean of the Gaussian before truncation, clipped to [0, 1].
    std : ndarray
        Its standard deviation, >= 0; broadcastable against ``mean``.

    Returns
    -------
    ndarray, the broadcast shape of ``mean`` and ``std``
        The truncated distribution's variance, >= 0.
    """
    mean, std = np.broadcast_arrays(np.clip(np.asarray(mean, float), 0.0, 1.0), np.asarray(std, float))
    safe = np.where(std > 0, std, 1.0)
    a, b = -mean / safe, (1.0 - mean) / safe
    mass = np.maximum(special.ndtr(b) - special.ndtr(a), TINY)
    pa, pb = np.exp(-0.5 * a * a) / np.sqrt(2 * np.pi), np.exp(-0.5 * b * b) / np.sqrt(2 * np.pi)
    ratio = (pa - pb) / mass
    value = safe**2 * (1.0 + (a * pa - b * pb) / mass - ratio**2)
    return np.where(std > 0, np.maximum(value, 0.0), 0.0)


def log_moments_gaussian(m: np.ndarray, s2: np.ndarray, tilted: bool) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of ``log X`` for ``X`` of mean ``m`` and variance ``s2``, or for that
    ``X`` tilted by itself (density times ``x``: mean ``m + s2/m``, variance ``s2 - s2^2/m^2``).

    With ``X = m (1 + e)`` and ``e`` Gaussian of variance ``c^2 = s2 / m^2``, the series of
    ``log(1 + e)`` to fourth order gives ``E = log m - c^2/2 - 3c^4/4`` and
    ``Var = c^2 + 5c^4/2`` (the first-order delta method alone underestimates the variance by a
    quarter at ``c = 0.3``). ``c`` is capped at 0.5, where the series stops being useful.

    Parameters
    ----------
    m : ndarray
        Mean of ``X``, a probability; floored at ``TINY``.
    s2 : ndarray
        Variance of ``X``, >= 0; the shape of ``m``.
    tilted : bool
        Take the moments of ``X`` tilted by itself.

    Returns
    -------
    mean, variance : ndarray, shape of ``m``
        Of ``log X`` (natural log).
    """
    m = np.maximum(m, TINY)
    if tilted:
        m, s2 = m + s2 / m, np.maximum(s2 - s2**2 / m**2, 0.0)
    c2 = np.minimum(s2 / (m * m), 0.25)
    return np.log(m) - c2 / 2.0 - 0.75 * c2 * c2, c2 + 2.5 * c2 * c2


def log_moments_beta(mean: np.ndarray, std: np.ndarray, tilted: bool) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of ``log Y`` for ``Y ~ Beta`` of that mean and std (exact), or tilted
    by itself (``Beta(a + 1, b)``); a fixed ``Y`` where ``std`` is 0.

    Parameters
    ----------
    mean : ndarray
        Mean of ``Y``, in (0, 1).
    std : ndarray
        Its standard deviation, >= 0; broadcastable against ``mean``.
    tilted : bool
        Take the moments of ``Y`` tilted by itself.

    Returns
    -------
    mean, variance : ndarray, the broadcast shape of ``mean`` and ``std``
        Of ``log Y`` (natural log).
    """
    mean, std = np.broadcast_arrays(np.asarray(mean, float), np.asarray(std, float))
    uncertain = std > 0
    safe = np.where(uncertain, std, 1.0)
    common = np.maximum(mean * (1.0 - mean) / safe**2 - 1.0, TINY)
    a, b = mean * common + (1.0 if tilted else 0.0), (1.0 - mean) * common
    log_mean = np.where(uncertain, special.digamma(a) - special.digamma(a + b), np.log(np.maximum(mean, TINY)))
    log_var = np.where(uncertain, special.polygamma(1, a) - special.polygamma(1, a + b), 0.0)
    return log_mean, log_var


@functools.cache
def hermite_rule() -> tuple[np.ndarray, np.ndarray]:
    """The ``HERMITE_NODES`` probabilists' Gauss-Hermite nodes and their weights, normalised to
    sum to one (read-only)."""
    nodes, weights = np.polynomial.hermite_e.hermegauss(HERMITE_NODES)
    weights = weights / weights.sum()
    nodes.flags.writeable = weights.flags.writeable = False
    return nodes, weights


def sigmoid_moments(location: np.ndarray, variance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``E[sigma(X)]`` and ``E[sigma(X)^2]`` for ``X ~ N(location, variance)``, by Gauss-Hermite.

    The numpy form of :func:`.moment_kernels.sigmoid_moments_compiled`, which the filter runs.

    Parameters
    ----------
    location : ndarray, shape (n,)
        Mean of the log-odds ``X``.
    variance : ndarray, shape (n,)
        Its variance, >= 0.

    Returns
    -------
    first, second : ndarray, shape (n,)
        ``E[sigma(X)]`` and ``E[sigma(X)^2]``, in [0, 1].
    """
    nodes, weights = hermite_rule()
    x = location[:, None] + np.sqrt(variance)[:, None] * nodes
    s = special.expit(x)
    # sums, not a BLAS product: its rounding depends on the thread count, and a map must not
    return np.sum(s * weights, axis=1), np.sum(s * s * weights, axis=1)


class MomentFilter:
    """The exact posterior mean of the particle filter's model, with a propagated variance.

    ``variance`` is the variance of P(occupied) over the posterior of the likelihood draws,
    the quantity the particle filter estimates by its particles' spread.
    """

    name: ClassVar[str] = "moment"

    @dataclass(frozen=True)
    class Params:
        """No parameters: the prior is 0.5, exactly, as the particle filter's default."""

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params
        self.store = context.store
        # per mixture component (occupied, empty): sums of the tilted means and variances of r_t
        zero = (np.float64, 0.0)
        self.cells = self.store.layers(self.name, log_odds=zero, mean_occupied=zero, var_occupied=zero,
                                       mean_empty=zero, var_empty=zero, observations=(np.int32, 0))

    def update(self, measurements: CellMeasurements) -> None:
        """Add one scan's terms to the observed cells' sums.

        Parameters
        ----------
        measurements : CellMeasurements
            One scan's decisions and likelihoods per observed cell, shape (n,) each, the cells
            distinct.

        Returns
        -------
        None
        """
        m, s = measurements, self.cells
        shape = m.cells.shape
        moment_update(s.log_odds, s.mean_occupied, s.var_occupied, s.mean_empty, s.var_empty,
                      s.observations, np.ascontiguousarray(m.cells, dtype=np.int64),
                      np.ascontiguousarray(m.detected, dtype=np.bool_),
                      *(np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=np.float64), shape))
                        for v in (m.theta_d, m.theta_d_std, m.theta_fa, m.theta_fa_std)))

    def mean_at(self, cells: np.ndarray) -> np.ndarray:
        """Current occupancy probability of flat cells.

        Parameters
        ----------
        cells : ndarray of int, shape (n,)
            Flat cell indices.

        Returns
        -------
        ndarray, shape (n,)
            The exact posterior mean, in [0, 1].
        """
        return special.expit(self.cells.log_odds[cells])

    def moments(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance of the given flat cells.

        Parameters
        ----------
        cells : ndarray of int, shape (n,)
            Flat cell indices.

        Returns
        -------
        mean : ndarray, shape (n,)
            Occupancy probability, in [0, 1].
        variance : ndarray, shape (n,)
            Variance of P(occupied) over the likelihood draws, in [0, mean (1 - mean)].
        """
        s = self.cells
        mean = special.expit(s.log_odds[cells])
        nodes, weights = hermite_rule()
        e_occ, e2_occ = sigmoid_moments_compiled(s.mean_occupied[cells], s.var_occupied[cells], nodes, weights)
        e_emp, e2_emp = sigmoid_moments_compiled(s.mean_empty[cells], s.var_empty[cells], nodes, weights)
        mixture_mean = mean * e_occ + (1.0 - mean) * e_emp
        variance = mean * e2_occ + (1.0 - mean) * e2_emp - mixture_mean**2
        # no variable in [0, 1] of this mean varies more; the Gaussian log-odds can claim more
        # where theta_fa's Beta is very skewed (relative spread above about 1)
        return mean, np.minimum(np.maximum(variance, 0.0), mean * (1.0 - mean))

    def map(self) -> OccupancyMap:
        """The map as it stands.

        Returns
        -------
        OccupancyMap
            ``mean`` and ``variance`` of the map's grid (0.5 and 0 where never observed).
        """
        store, observations = self.store, self.cells.observations

        def layers(cells):
            seen = observations[cells] > 0
            mean, variance = np.full(cells.size, 0.5), np.zeros(cells.size)
            mean[seen], variance[seen] = self.moments(cells[seen])
            return mean, variance, observations[cells]

        mean, variance, counts = store.dense_of(layers, (0.5, 0.0, np.int32(0)))
        return OccupancyMap(
            spec=store.map_spec(),
            mean=mean,
            variance=variance,
            observations=counts,
            variance_meaning="variance of P(occupied) over the likelihood draws (moments, Gaussian log-odds)",
        )
