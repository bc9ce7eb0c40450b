"""The evidential (Dempster-Shafer) occupancy filter (method.md 5.3, paper eq. 3)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from radarmap import BuildContext, CellMeasurements, OccupancyMap


def sensor_masses(detected: np.ndarray, theta_d: np.ndarray, theta_fa: np.ndarray):
    """Masses ``(m(O), m(E), m(Theta))`` of one decision, by Shafer's likelihood-based consonant
    belief function: the likelihood of the less likely hypothesis over that of the more likely
    one is the ignorance, the rest goes to the more likely hypothesis.

    On a detection the likelihoods are ``theta_d`` (occupied) and ``theta_fa`` (empty); on a miss
    ``1 - theta_d`` and ``1 - theta_fa``.

    Parameters
    ----------
    detected : ndarray of bool, shape (n,)
        The decisions.
    theta_d, theta_fa : ndarray, shape (n,)
        Probabilities of detection given occupied and given empty, in [0, 1].

    Returns
    -------
    m_occupied, m_empty, m_ignorance : ndarray, shape (n,)
        Masses in [0, 1] summing to 1; one of the first two is 0.
    """
    l_occupied = np.where(detected, theta_d, 1.0 - theta_d)
    l_empty = np.where(detected, theta_fa, 1.0 - theta_fa)
    high = np.maximum(l_occupied, l_empty)
    ignorance = np.where(high > 0, np.minimum(l_occupied, l_empty) / np.where(high > 0, high, 1.0), 1.0)
    belief = 1.0 - ignorance
    occupied_more = l_occupied >= l_empty
    return np.where(occupied_more, belief, 0.0), np.where(occupied_more, 0.0, belief), ignorance


def dempster(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]):
    """Dempster's rule on the frame {O, E}: ``(m(O), m(E), m(Theta), K)`` with the conflict
    ``K = a_O b_E + a_E b_O`` normalised away. Where ``K = 1`` (total conflict) the first
    argument's masses are kept.

    Parameters
    ----------
    a, b : tuple of three ndarray, each shape (n,)
        Masses ``(m(O), m(E), m(Theta))``, each triple summing to 1.

    Returns
    -------
    m_occupied, m_empty, m_ignorance : ndarray, shape (n,)
        The combined masses, summing to 1.
    conflict : ndarray, shape (n,)
        ``K``, in [0, 1].
    """
    a_o, a_e, a_t = a
    b_o, b_e, b_t = b
    conflict = a_o * b_e + a_e * b_o
    n_o = a_o * b_o + a_o * b_t + a_t * b_o
    n_e = a_e * b_e + a_e * b_t + a_t * b_e
    n_t = a_t * b_t
    # Normalising by the sum of the numerators rather than by 1 - K keeps the masses summing to
    # one: near-certain cells otherwise amplify rounding by 1 / (1 - K) on every opposing update.
    keep = n_o + n_e + n_t
    ok = keep > 0
    norm = np.where(ok, keep, 1.0)
    m_o = np.where(ok, n_o / norm, a_o)
    m_e = np.where(ok, n_e / norm, a_e)
    m_t = np.where(ok, n_t / norm, a_t)
    return m_o, m_e, m_t, conflict


#: The least m(Theta) a cell keeps: the smallest normal float64.
IGNORANCE_FLOOR = float(np.finfo(np.float64).tiny)


class EvidentialFilter:
    """Per cell the masses of occupied, empty and ignorance, from total ignorance.

    Mean: the pignistic probability ``BetP(O) = m(O) + m(Theta) / 2``. Variance: that of the
    uniform distribution on the belief-plausibility interval ``[m(O), m(O) + m(Theta)]``,
    ``m(Theta)^2 / 12``. Layers: the masses, and the conflict, the share of all mass Dempster's
    rule has discarded, ``1 - prod_t (1 - K_t)``.
    """

    name: ClassVar[str] = "evidential"

    @dataclass(frozen=True)
    class Params:
        """No parameters: the prior is total ignorance, m(Theta) = 1."""

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params
        self.store = context.store
        # log_kept: the sum of log(1 - K_t)
        self.cells = self.store.layers(self.name, m_occupied=(np.float64, 0.0), m_empty=(np.float64, 0.0),
                                       m_ignorance=(np.float64, 1.0), log_kept=(np.float64, 0.0),
                                       observations=(np.int32, 0))

    def update(self, measurements: CellMeasurements) -> None:
        """Combine each observed cell's masses with the masses of its decision (Dempster's rule).

        Parameters
        ----------
        measurements : CellMeasurements
            One scan's decisions and mean likelihoods per observed cell, shape (n,) each (the
            likelihoods may be scalars, broadcast), the cells distinct.

        Returns
        -------
        None
        """
        m, s = measurements, self.cells
        c = m.cells
        sensor = sensor_masses(m.detected, np.broadcast_to(m.theta_d, c.shape), np.broadcast_to(m.theta_fa, c.shape))
        o, e, t, conflict = dempster((s.m_occupied[c], s.m_empty[c], s.m_ignorance[c]), sensor)
        # m(Theta) is the way the opposite evidence comes in: at 0 (underflowed, after about 55
        # strong detections) m(O) = 1 could never change again; the smallest normal keeps it open
        s.m_occupied[c], s.m_empty[c], s.m_ignorance[c] = o, e, np.maximum(t, IGNORANCE_FLOOR)
        s.log_kept[c] += np.log1p(-np.minimum(conflict, 1.0 - 1e-15))
        s.observations[c] += 1

    def mean_at(self, cells: np.ndarray) -> np.ndarray:
        """Pignistic probability of occupancy ``m(O) + m(Theta) / 2`` of flat cells.

        Parameters
        ----------
        cells : ndarray of int, shape (n,)
            Flat cell indices.

        Returns
        -------
        ndarray, shape (n,)
            In [0, 1].
        """
        return self.cells.m_occupied[cells] + 0.5 * self.cells.m_ignorance[cells]

    def map(self) -> OccupancyMap:
        """The map as it stands.

        Returns
        -------
        OccupancyMap
            ``mean`` (pignistic), ``variance`` ``m(Theta)^2 / 12`` and the layers ``m_occupied``,
            ``m_empty``, ``m_ignorance`` and ``conflict``, of the grid's shape.
        """
        dense, s = self.store.dense, self.cells
        m_occupied, m_ignorance = dense(s.m_occupied, 0.0), dense(s.m_ignorance, 1.0)
        return OccupancyMap(
            spec=self.store.map_spec(),
            mean=m_occupied + 0.5 * m_ignorance,
            variance=m_ignorance**2 / 12.0,
            observations=dense(s.observations, 0),
            variance_meaning="m(Theta)^2 / 12: uniform on the belief-plausibility interval",
            layers={"m_occupied": m_occupied, "m_empty": dense(s.m_empty, 0.0), "m_ignorance": m_ignorance,
                    "conflict": -np.expm1(dense(s.log_kept, 0.0))},
        )
