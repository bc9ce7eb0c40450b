"""One scan's polar measurements onto the grid: at most one measurement per cell (method.md 6).

Two kinds of cell are observed by a scan:

- cells holding bin centres (near the sensor, where bins are finer than cells) aggregate the
  bins whose centre falls inside them;
- cells inside the scan's footprint that hold no bin centre (at long range, where the beams
  are farther apart than a cell is wide) aggregate the bins of the beams that cross them, over
  the cell's range extent: those of the nearest azimuth, and of its neighbour where the cell
  reaches past the half-way line between the two. A point target anywhere in such a cell lies
  in one of those bins.

In both cases the cell's decision is a detection if any of its ``n`` bins detected; its
false-alarm likelihood is ``1 - prod(1 - theta_fa)`` over the bins, and its detection
likelihood that of the strongest bin (highest ``theta_d``) together with the other bins' false
alarms, ``1 - (1 - theta_d*) prod_{b != *}(1 - theta_fa_b)``. Standard deviations are
propagated to first order; the uncertainty of ``theta_fa`` is taken as common to a scan's bins.
Likelihoods marked ``per_cell`` (an inverse sensor model) describe the cell's decision
directly: the strongest bin's values are passed on as they are.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .crossing_kernels import cells_crossed
from .geometry import AzimuthLookup
from .grid import BlockStore, GridSpec
from .projection_kernels import cells_of_bins, distinct_pairs, measurement_of_bins, sums_per_cell, values_of_codes
from .types import CellMeasurements, Detections, Likelihoods, Scan

FA_MAX = 1.0 - 1e-12


def project_to_grid(
    scan: Scan, detections: Detections, likelihoods: Likelihoods, grid: BlockStore | GridSpec, *,
    index_bins: bool = False,
) -> CellMeasurements:
    """Aggregate one scan's measurements into at most one measurement per grid cell.

    Parameters
    ----------
    scan : Scan
        Supplies the geometry: azimuths, ranges and the pose of every azimuth.
    detections : Detections
        The decisions ``mask``, shape (n_azimuths, n_bins).
    likelihoods : Likelihoods
        Per-bin likelihoods; bins not ``informative`` are left out.
    grid : BlockStore or GridSpec
        The map's cells; blocks the scan touches first are allocated. A GridSpec stands for
        a store of its own (a bounded grid's flat index is then the row-major index).

    Returns
    -------
    CellMeasurements
        Cells holding bin centres first, then the cells crossed by beams, each part in
        lattice order (by row, then column), ``cells`` flat indices into the store's pool.
    """
    if isinstance(grid, GridSpec) and not grid.bounded:
        raise ValueError("project_to_grid: a growing grid's cells are a store's; pass the BlockStore")
    store = grid if isinstance(grid, BlockStore) else BlockStore(grid)
    bins = _BinValues(scan.power.shape, detections, likelihoods)
    poses = scan.poses_per_azimuth()
    window = _Window.of(scan, poses, store)
    centres, counts, n_inside, n_outside = _cells_of_bin_centres(scan, poses, bins, window, index_bins)
    crossed = _cells_crossed_by_beams(scan, poses, counts, bins, window)
    parts = [centres] if crossed is None else [centres, crossed]
    local = np.concatenate([p.cells for p in parts])
    ey, ex = np.divmod(local, window.n_x)
    return CellMeasurements(
        cells=store.locate(ex + window.x0, ey + window.y0),
        detected=np.concatenate([p.detected for p in parts]),
        theta_d=np.concatenate([p.theta_d for p in parts]),
        theta_d_std=np.concatenate([p.theta_d_std for p in parts]),
        theta_fa=np.concatenate([p.theta_fa for p in parts]),
        theta_fa_std=np.concatenate([p.theta_fa_std for p in parts]),
        n_bins=np.concatenate([p.n_bins for p in parts]),
        n_bins_inside=n_inside,
        n_bins_outside=n_outside,
        of_bin=centres.of_bin,
    )


@dataclass(frozen=True)
class _Window:
    """The lattice cells a scan can reach, clipped to the grid's bounds.

    Coordinates are measured in cells from a corner chosen from the scan's poses alone, not
    from the bounds, so that a bounded and a growing grid compute every bin's cell identically.

    Attributes
    ----------
    pose_x, pose_y : ndarray of float32, shape (n_azimuths,)
        Each azimuth's sensor position in cells from the corner.
    lo_x, lo_y, n_x, n_y : int
        The window, from the corner: cells ``[lo, lo + n)`` per axis (n = 0: the scan reaches
        no cell of the grid).
    x0, y0 : int
        Lattice cell of the window's first cell.
    anchor_m : tuple of float
        Map-frame position of lattice cell (0, 0)'s corner.
    resolution_m : float
    """

    pose_x: np.ndarray
    pose_y: np.ndarray
    lo_x: int
    lo_y: int
    n_x: int
    n_y: int
    x0: int
    y0: int
    anchor_m: tuple[float, float]
    resolution_m: float

    @classmethod
    def of(cls, scan: Scan, poses: np.ndarray, store: BlockStore) -> _Window:
        inv_res = 1.0 / store.spec.resolution_m
        reach = scan.n_bins * scan.resolution_m * inv_res + 2.0
        px = (poses[:, 0] - store.anchor_m[0]) * inv_res
        py = (poses[:, 1] - store.anchor_m[1]) * inv_res
        cx, cy = math.floor(px.min() - reach), math.floor(py.min() - reach)
        x0, y0, x1, y1 = store.block_window(cx, cy, math.ceil(px.max() + reach) + 1, math.ceil(py.max() + reach) + 1)
        return cls((px - cx).astype(np.float32), (py - cy).astype(np.float32), x0 - cx, y0 - cy,
                   max(x1 - x0, 0), max(y1 - y0, 0), x0, y0, store.anchor_m, store.spec.resolution_m)

    def centres_m(self, ex: np.ndarray, ey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame centres of window cells."""
        res = self.resolution_m
        return (self.anchor_m[0] + (ex + self.x0 + 0.5) * res, self.anchor_m[1] + (ey + self.y0 + 0.5) * res)


class _BinValues:
    """A scan's per-bin values, broadcast to ``(n_azimuths, n_bins)`` (scalars kept as scalars)."""

    def __init__(self, shape: tuple[int, int], detections: Detections, likelihoods: Likelihoods) -> None:
        self.shape = shape
        self.mask = detections.mask
        self.informative = np.broadcast_to(likelihoods.informative, shape)
        self.theta_d = _squeeze(likelihoods.theta_d, shape)
        self.theta_d_std = _squeeze(likelihoods.theta_d_std, shape)
        theta_fa_std = _squeeze(likelihoods.theta_fa_std, shape)
        self.log_keep, self.fa_sensitivity = _false_alarm_terms(_squeeze(likelihoods.theta_fa, shape), theta_fa_std)
        self.theta_fa_std = theta_fa_std
        self.per_cell = likelihoods.per_cell
        self.uniform = all(np.ndim(v) == 0 for v in (self.theta_d, self.theta_d_std, self.log_keep, theta_fa_std))


def _squeeze(values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``values`` broadcast to ``shape``, or a 0-d array when it is one value for all bins."""
    values = np.asarray(values, dtype=float)
    return values.reshape(()) if values.size == 1 else np.broadcast_to(values, shape)


def _false_alarm_terms(theta_fa: np.ndarray, theta_fa_std: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``log(1 - theta_fa)`` and ``theta_fa_std / (1 - theta_fa)`` (the sensitivities of the
    ``1 - theta_fa`` terms) of every bin, each the shape of its inputs.

    A scan's false-alarm likelihoods take a few values (one per context), so numpy's functions
    run once per distinct pair of values and the bins take theirs: the same numbers as numpy
    computing every bin, without a logarithm per bin.
    """
    def terms(fa, std):
        log_keep = np.log1p(-np.minimum(fa, FA_MAX))
        return log_keep, std / np.exp(log_keep)

    if np.ndim(theta_fa) == 0 and np.ndim(theta_fa_std) == 0:
        return terms(theta_fa, theta_fa_std)
    shape = np.broadcast_shapes(theta_fa.shape, theta_fa_std.shape)
    fa, std = np.broadcast_to(theta_fa, shape), np.broadcast_to(theta_fa_std, shape)
    found = distinct_pairs(fa, std)
    if found is None:
        return terms(theta_fa, theta_fa_std)
    codes, first_at = found
    log_keep, sensitivity = terms(fa.flat[first_at], std.flat[first_at])
    return (log_keep[0].reshape(()) if np.ndim(theta_fa) == 0 else values_of_codes(codes, log_keep),
            values_of_codes(codes, sensitivity))


def _value(values: np.ndarray, flat_index: np.ndarray) -> np.ndarray:
    """The values of the bins at flat (row-major) indices; a scalar stays a scalar."""
    if np.ndim(values) == 0:
        return values
    if values.flags.c_contiguous:
        return values.reshape(-1)[flat_index]
    if values.strides[0] == 0:                      # one row broadcast to every azimuth
        return values[0, flat_index % values.shape[1]]
    a, k = np.divmod(flat_index, values.shape[1])
    return values[a, k]


def _aggregate(cells, detected, n_bins, log_q, fa_sensitivity, theta_d, theta_d_std, log_keep,
               per_cell: bool = False, fa_std=None) -> CellMeasurements:
    """Cell likelihoods from the sums over its bins and the values of its strongest bin."""
    if per_cell:
        return CellMeasurements(cells=cells, detected=detected,
                                theta_d=np.broadcast_to(theta_d, cells.shape),
                                theta_d_std=np.broadcast_to(theta_d_std, cells.shape),
                                theta_fa=np.broadcast_to(-np.expm1(log_keep), cells.shape),
                                theta_fa_std=np.broadcast_to(fa_std, cells.shape), n_bins=n_bins)
    others_keep = np.exp(log_q - log_keep)
    return CellMeasurements(
        cells=cells,
        detected=detected,
        theta_d=np.broadcast_to(1.0 - (1.0 - theta_d) * others_keep, cells.shape),
        theta_d_std=np.broadcast_to(theta_d_std * others_keep, cells.shape),
        theta_fa=-np.expm1(log_q),
        theta_fa_std=np.exp(log_q) * fa_sensitivity,
        n_bins=n_bins,
    )


def _cells_of_bin_centres(scan: Scan, poses: np.ndarray, bins: _BinValues, window: _Window,
                          index_bins: bool = False):
    """Aggregate the bins whose centre falls into each cell of the window (and, with
    ``index_bins``, give every bin the index of its cell's measurement)."""
    n_x, n_y = window.n_x, window.n_y
    inv_res = 1.0 / window.resolution_m
    heading = poses[:, 2] + scan.azimuths_rad
    # window coordinates of every bin centre in float32 (a thousandth of a cell across any
    # window), truncated to cells: every coordinate kept is non-negative
    n_informative = int(np.count_nonzero(bins.informative))
    cell, counts, n_inside = cells_of_bins(
        (np.cos(heading) * inv_res).astype(np.float32), (np.sin(heading) * inv_res).astype(np.float32),
        scan.ranges_m.astype(np.float32), window.pose_x, window.pose_y, window.lo_x, window.lo_y, n_x, n_y,
        bins.informative if n_informative < bins.informative.size else None)
    cells = np.flatnonzero(counts)
    n_bins = counts[cells]
    shape = bins.shape
    scalar_sums = np.ndim(bins.log_keep) == 0 and np.ndim(bins.fa_sensitivity) == 0
    detected, log_q, fa_sensitivity, strongest = sums_per_cell(
        cell, cells, counts.size, bins.mask, np.broadcast_to(bins.log_keep, shape),
        np.broadcast_to(bins.fa_sensitivity, shape), np.broadcast_to(bins.theta_d, shape),
        sum_values=not scalar_sums, strongest_score=not bins.uniform)
    if np.ndim(bins.log_keep) == 0:
        log_q = n_bins * bins.log_keep
    if np.ndim(bins.fa_sensitivity) == 0:
        fa_sensitivity = n_bins * bins.fa_sensitivity
    if bins.uniform:
        theta_d, theta_d_std, log_keep, fa_std = bins.theta_d, bins.theta_d_std, bins.log_keep, bins.theta_fa_std
    else:
        # the strongest bin of each cell: highest theta_d (the last of equals)
        theta_d, theta_d_std = _value(bins.theta_d, strongest), _value(bins.theta_d_std, strongest)
        log_keep, fa_std = _value(bins.log_keep, strongest), _value(bins.theta_fa_std, strongest)
    aggregated = _aggregate(cells, detected, n_bins, log_q, fa_sensitivity, theta_d, theta_d_std, log_keep,
                            bins.per_cell, fa_std)
    if index_bins:
        aggregated = dataclasses.replace(aggregated, of_bin=measurement_of_bins(cell, cells, counts.size))
    return aggregated, counts, n_inside, n_informative - n_inside


def _cells_crossed_by_beams(scan: Scan, poses: np.ndarray, counts: np.ndarray, bins: _BinValues,
                            window: _Window) -> CellMeasurements | None:
    """Cells of the footprint that hold no bin centre, from the beams that cross them."""
    if scan.n_azimuths < 2 or window.n_x == 0 or window.n_y == 0:
        return None
    half_diagonal = window.resolution_m * np.sqrt(0.5)
    spread = float(np.max(np.hypot(poses[:, 0] - scan.pose.x_m, poses[:, 1] - scan.pose.y_m)))
    reach = scan.n_bins * scan.resolution_m + spread + half_diagonal
    values = tuple(np.broadcast_to(v, bins.shape) for v in (bins.mask, bins.informative, bins.theta_d, bins.log_keep,
                                                            bins.fa_sensitivity))
    cells, n_bins, detected, log_q, fa_sensitivity, strongest = cells_crossed(
        counts, window, scan.pose.as_array(), reach, half_diagonal, poses, scan.azimuths_rad,
        AzimuthLookup(scan.azimuths_rad), scan.resolution_m, values)
    if cells.size == 0:
        return None
    return _aggregate(cells, detected, n_bins, log_q, fa_sensitivity, _value(bins.theta_d, strongest),
                      _value(bins.theta_d_std, strongest), _value(bins.log_keep, strongest), bins.per_cell,
                      _value(bins.theta_fa_std, strongest))
