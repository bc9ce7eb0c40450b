"""The paper's particle filter over occupancy and measurement likelihoods (method.md 5.2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from radarmap import BuildContext, CellMeasurements, OccupancyMap, check_range

from .particle_kernels import decode, encode, full_update, paired_update, weighted_means
from .streams import draw_key


class ParticleFilter:
    """Per cell, ``n_particles`` occupancy probabilities with weights, updated with likelihoods
    drawn from the estimator's distributions (the measurement likelihoods as random states).

    ``mixing: paired`` (the fast default) lets every particle draw its own likelihoods and
    resamples a cell when its effective sample size drops below ``resample_below * N``;
    ``full`` is the paper's mixing of N particles with M likelihood samples. The reported
    variance is the weighted variance of the particles: how uncertain P(occupied) remains given
    the uncertainty of the likelihoods. Particles live only for cells a scan has observed
    (cells x particles), float64 (or float32: ``storage``) and stored as the smaller of p and
    1 - p (see :mod:`.particle_kernels`), so that a cell certain after many detections or misses
    can still be brought back by the opposite evidence; weights float32. The randomness comes
    from the run's seed alone: one key per update, each cell a stream of it, so that cells are
    updated in parallel with the same result for any thread count.
    """

    name: ClassVar[str] = "particle"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        n_particles : int
        mixing : "paired" or "full"
        n_likelihood_samples : int
            M, the likelihood samples per update in ``full`` mixing.
        resample_below : float
            ``paired``: resample a cell when its ESS is below this fraction of ``n_particles``.
        prior : "half" or "uniform"
            Every particle at 0.5 (method.md's default), or drawn from U(0, 1) (the paper's
            experiment).
        storage : "float64" or "float32"
            The particles' type. float32 halves their memory (800 bytes an observed cell at
            N = 100 with the weights, against 1200), but keeps only 1e-38 at either end: on the
            car park (tests/test_experiment2.py) cells seen a hundred times reach the floor and
            tie, and ROC AUC falls from 0.754 to 0.540, so float64 is the default.
        """

        n_particles: int = 100
        mixing: Literal["paired", "full"] = "paired"
        n_likelihood_samples: int = 10
        resample_below: float = 0.5
        prior: Literal["half", "uniform"] = "half"
        storage: Literal["float64", "float32"] = "float64"

        def __post_init__(self) -> None:
            check_range("n_particles", self.n_particles, low=1, high=100_000)
            check_range("n_likelihood_samples", self.n_likelihood_samples, low=1, high=10_000)
            check_range("resample_below", self.resample_below, low=0.0, high=1.0)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params
        self.store = context.store
        self.rng = context.rng
        n = params.n_particles
        # rows of particles and weights for the cells observed so far; each cell its row or -1
        self.cells = self.store.layers(self.name, row=(np.int32, -1), observations=(np.int32, 0))
        self._particles = self.store.rows(f"{self.name}.particles", np.dtype(params.storage), (n,), 0.5)
        self._weights = self.store.rows(f"{self.name}.weights", np.float32, (n,), 1.0 / n)

    @property
    def particles(self) -> np.ndarray:
        """The stored particles, a row per observed cell, shape (n_rows, n_particles) (encoded:
        see :mod:`.particle_kernels`)."""
        return self._particles.values

    @property
    def weights(self) -> np.ndarray:
        """Their weights, float32, shape (n_rows, n_particles)."""
        return self._weights.values

    @property
    def n_rows(self) -> int:
        """Cells holding particles (observed at least once)."""
        return self._particles.n

    def _rows(self, cells: np.ndarray) -> np.ndarray:
        """The particle rows of ``cells``, allocating (at the prior) those seen for the first time."""
        new = cells[self.cells.row[cells] < 0]
        if new.size:
            first, needed = self.n_rows, self.n_rows + new.size
            self.store.check_memory(new.size * (self._particles.row_bytes + self._weights.row_bytes),
                                    f"particles for {new.size} newly observed cells")
            self._particles.resize(needed)
            self._weights.resize(needed)
            if self.params.prior == "uniform":
                self._particles.values[first:] = encode(self.rng.random((new.size, self.params.n_particles)))
            self.cells.row[new] = np.arange(first, needed)
        return self.cells.row[cells]

    def update(self, measurements: CellMeasurements) -> None:
        """Pass the observed cells' particles through one scan's decisions, with likelihoods
        drawn from the measurements' distributions.

        Parameters
        ----------
        measurements : CellMeasurements
            One scan's decisions and likelihoods per observed cell, shape (n,) each (the
            likelihoods may be scalars, broadcast), the cells distinct.

        Returns
        -------
        None
        """
        m = measurements
        rows = self._rows(m.cells)
        arrays = [np.ascontiguousarray(np.broadcast_to(v, m.cells.shape), dtype=np.float64)
                  for v in (m.theta_d, m.theta_d_std, m.theta_fa, m.theta_fa_std)]
        if self.params.mixing == "paired":
            paired_update(self._particles.values, self._weights.values, rows, m.detected, *arrays,
                          self.params.resample_below, draw_key(self.rng))
        else:
            full_update(self._particles.values, self._weights.values, rows, m.detected, *arrays,
                        self.params.n_likelihood_samples, draw_key(self.rng))
        self.cells.observations[m.cells] += 1

    def particles_of(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Particles and weights of flat cells; NaN rows for cells never observed.

        Parameters
        ----------
        cells : ndarray of int, shape (n,)
            Flat cell indices.

        Returns
        -------
        particles : ndarray of float64, shape (n, n_particles)
            Occupancy probabilities, in [0, 1].
        weights : ndarray of float32, shape (n, n_particles)
            Their weights; each observed row sums to 1.
        """
        rows = self.cells.row[cells]
        particles = np.full((cells.size, self.params.n_particles), np.nan)
        weights = np.full((cells.size, self.params.n_particles), np.nan, dtype=np.float32)
        seen = rows >= 0
        particles[seen] = decode(self._particles.values[rows[seen]])
        weights[seen] = self._weights.values[rows[seen]]
        return particles, weights

    def _moments(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = decode(self._particles.values[rows])
        w = self._weights.values[rows].astype(np.float64)
        w /= w.sum(axis=1, keepdims=True)
        mean = np.einsum("ij,ij->i", w, p)
        variance = np.einsum("ij,ij->i", w, (p - mean[:, None]) ** 2)
        return mean, variance

    def mean_at(self, cells: np.ndarray) -> np.ndarray:
        """Current occupancy probability of flat cells: the weighted mean of their particles.

        Parameters
        ----------
        cells : ndarray of int, shape (n,)
            Flat cell indices.

        Returns
        -------
        ndarray, shape (n,)
            In [0, 1]; 0.5 for cells never observed.
        """
        mean = np.empty(cells.size)
        weighted_means(self._particles.values, self._weights.values, self.cells.row[cells], mean)
        return mean

    def map(self) -> OccupancyMap:
        """The map as it stands.

        Returns
        -------
        OccupancyMap
            ``mean`` and ``variance`` (weighted, of the particles) of the map's grid; 0.5 and
            the prior's variance (0, or 1/12 for ``prior: uniform``) where never observed.
        """
        store, observations = self.store, self.cells.observations
        prior_variance = 1.0 / 12.0 if self.params.prior == "uniform" else 0.0

        def layers(cells):
            rows = self.cells.row[cells]
            seen = rows >= 0
            mean, variance = np.full(cells.size, 0.5), np.full(cells.size, prior_variance)
            mean[seen], variance[seen] = self._moments(rows[seen])
            return mean, variance, observations[cells]

        mean, variance, counts = store.dense_of(layers, (0.5, prior_variance, np.int32(0)))
        return OccupancyMap(
            spec=store.map_spec(),
            mean=mean,
            variance=variance,
            observations=counts,
            variance_meaning="weighted variance of the occupancy particles (uncertainty from the likelihoods)",
        )
