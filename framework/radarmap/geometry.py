"""Geometry between polar scans and the grid: poses, azimuth search, bin positions.

The SE(2) functions live in :mod:`radarmap.se2` and are re-exported here; the projection of a
scan onto the grid is :func:`radarmap.projection.project_to_grid`.
"""

from __future__ import annotations

import numpy as np

from .se2 import compose, interpolate_poses, inverse, se2_exp, se2_log, wrap_angle
from .types import Scan

__all__ = ["AzimuthLookup", "bin_positions", "compose", "interpolate_poses", "inverse", "se2_exp", "se2_log",
           "wrap_angle"]


class AzimuthLookup:
    """Nearest-azimuth search for one scan's beam angles.

    Also tells whether a bearing lies within half the gap from its nearest azimuth to that
    azimuth's nearer neighbour, so that a sector scan does not claim cells outside its sector.
    Uniformly spaced azimuths (the usual case) are found by arithmetic, others by bisection.

    Parameters
    ----------
    azimuths_rad : ndarray, shape (n_azimuths,)
        Needs at least two azimuths.
    """

    def __init__(self, azimuths_rad: np.ndarray) -> None:
        wrapped = np.mod(azimuths_rad, 2.0 * np.pi)
        self.order = np.argsort(wrapped, kind="stable")
        self.sorted = wrapped[self.order]
        gaps = np.diff(np.concatenate([self.sorted, self.sorted[:1] + 2.0 * np.pi]))
        self.half_width = 0.5 * np.minimum(gaps, np.roll(gaps, 1)) * (1.0 + 1e-9)
        self.gaps = gaps
        self.rank = np.empty(self.order.size, dtype=np.intp)
        self.rank[self.order] = np.arange(self.order.size)
        self.step = 2.0 * np.pi / self.sorted.size
        self.uniform = bool(np.allclose(gaps, self.step, rtol=1e-6, atol=1e-9))

    def neighbour(self, rows: np.ndarray, side: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The azimuth next to each of ``rows`` on ``side`` (+1: larger angle), and the angle to it."""
        n = self.sorted.size
        rank = self.rank[rows]
        gap = np.where(side > 0, self.gaps[rank], self.gaps[(rank - 1) % n])
        return self.order[(rank + side) % n], gap

    def __call__(self, bearing_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices (into the scan's rows) of the nearest azimuths, and the within-sector mask."""
        n = self.sorted.size
        b = np.mod(bearing_rad, 2.0 * np.pi)
        if self.uniform:
            nearest = np.rint((b - self.sorted[0]) / self.step).astype(np.intp) % n
            return self.order[nearest], np.ones(b.shape, dtype=bool)
        upper = np.searchsorted(self.sorted, b) % n
        lower = (upper - 1) % n
        d_upper = np.abs(wrap_angle(b - self.sorted[upper]))
        d_lower = np.abs(wrap_angle(b - self.sorted[lower]))
        nearest = np.where(d_upper < d_lower, upper, lower)
        within = np.minimum(d_upper, d_lower) <= self.half_width[nearest]
        return self.order[nearest], within


def bin_positions(scan: Scan, mask: np.ndarray) -> np.ndarray:
    """Map-frame positions of the centres of the bins selected by ``mask``.

    Parameters
    ----------
    scan : Scan
    mask : ndarray of bool, shape (n_azimuths, n_bins)

    Returns
    -------
    ndarray, shape (n, 2)
    """
    a, k = np.nonzero(mask)
    poses = scan.poses_per_azimuth()
    heading = poses[a, 2] + scan.azimuths_rad[a]
    r = (k + 0.5) * scan.resolution_m
    return np.column_stack([poses[a, 0] + r * np.cos(heading), poses[a, 1] + r * np.sin(heading)])
