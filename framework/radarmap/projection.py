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
from .projection_kernels import (
    cell_likelihoods,
    cells_of_bins,
    distinct_pairs,
    measurement_of_bins,
    sums_per_cell,
    values_of_codes,
)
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
    """A scan's per-bin values, broadcast to ``(n_azimuths, n_bins)`` (scalars kept as scalars).

    The false-alarm terms ``log(1 - theta_fa)`` and ``theta_fa_std / (1 - theta_fa)`` and
    ``theta_fa_std`` are kept as tables indexed by a code per bin (``fa_codes``), one entry per
    distinct ``(theta_fa, theta_fa_std)`` of the scan (a few: one per context); where there are
    too many, the codes are the bins' flat indices into tables of every bin.
    """

    def __init__(self, shape: tuple[int, int], detections: Detections, likelihoods: Likelihoods) -> None:
        self.shape = shape
        self.mask = detections.mask
        self.informative = np.broadcast_to(likelihoods.informative, shape)
        self.theta_d = _squeeze(likelihoods.theta_d, shape)
        self.theta_d_std = _squeeze(likelihoods.theta_d_std, shape)
        theta_fa, theta_fa_std = _squeeze(likelihoods.theta_fa, shape), _squeeze(likelihoods.theta_fa_std, shape)
        self.fa_codes, self.log_keep_table, self.fa_sensitivity_table, self.theta_fa_std_table = \
            _false_alarm_codes(theta_fa, theta_fa_std)
        self.theta_fa_std = theta_fa_std
        #: one ``log(1 - theta_fa)`` for all bins; one sensitivity too
        self.log_keep_scalar = np.ndim(theta_fa) == 0
        self.fa_sensitivity_scalar = self.log_keep_scalar and np.ndim(theta_fa_std) == 0
        self.per_cell = likelihoods.per_cell
        self.uniform = (self.log_keep_scalar
                        and all(np.ndim(v) == 0 for v in (self.theta_d, self.theta_d_std, theta_fa_std)))

    @property
    def log_keep(self) -> np.ndarray:
        """``log(1 - theta_fa)`` of every bin (0-d where it is one value), decoded at every
        access (for the numpy reference; the passes read the codes)."""
        return _decoded(self.fa_codes, self.log_keep_table, self.log_keep_scalar, self.shape)

    @property
    def fa_sensitivity(self) -> np.ndarray:
        """``theta_fa_std / (1 - theta_fa)`` of every bin (0-d where it is one value), decoded at
        every access."""
        return _decoded(self.fa_codes, self.fa_sensitivity_table, self.fa_sensitivity_scalar, self.shape)

    def false_alarm_values(self, flat_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``log(1 - theta_fa)`` and ``theta_fa_std`` of the bins at flat (row-major) indices; a
        value that is one for all bins stays a scalar."""
        std_scalar = np.ndim(self.theta_fa_std) == 0
        if self.log_keep_scalar and std_scalar:
            return self.log_keep, self.theta_fa_std
        codes = self.fa_codes.reshape(-1)[flat_index]
        return (self.log_keep if self.log_keep_scalar else self.log_keep_table[codes],
                self.theta_fa_std if std_scalar else self.theta_fa_std_table[codes])


def _squeeze(values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``values`` broadcast to ``shape``, or a 0-d array when it is one value for all bins."""
    values = np.asarray(values, dtype=float)
    return values.reshape(()) if values.size == 1 else np.broadcast_to(values, shape)


def _false_alarm_codes(theta_fa: np.ndarray,
                       theta_fa_std: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each bin's code into tables of ``log(1 - theta_fa)``, ``theta_fa_std / (1 - theta_fa)``
    (the sensitivities of the ``1 - theta_fa`` terms) and ``theta_fa_std``.

    A scan's false-alarm likelihoods take a few values (one per context), so numpy's functions
    run once per distinct pair of values: the same numbers as numpy computing every bin, without
    a logarithm per bin, and a byte per bin to read instead of two floats.

    Parameters
    ----------
    theta_fa, theta_fa_std : ndarray, shape () or (n_azimuths, n_bins)
        As :func:`_squeeze` gives them (broadcast views allowed).

    Returns
    -------
    codes : ndarray of uint8, shape (n_azimuths, n_bins) (a broadcast of one code where both
        inputs are scalars), or of int64: the bins' flat indices where there are more than 64
        distinct pairs
    log_keep, sensitivity, std : ndarray of float64, shape (m,)
    """
    def terms(fa, std):
        log_keep = np.log1p(-np.minimum(fa, FA_MAX))
        return log_keep, std / np.exp(log_keep)

    if np.ndim(theta_fa) == 0 and np.ndim(theta_fa_std) == 0:
        log_keep, sensitivity = terms(theta_fa, theta_fa_std)
        return (np.zeros((1, 1), dtype=np.uint8), log_keep.reshape(1), sensitivity.reshape(1),
                np.reshape(theta_fa_std, 1))
    shape = np.broadcast_shapes(theta_fa.shape, theta_fa_std.shape)
    fa, std = np.broadcast_to(theta_fa, shape), np.broadcast_to(theta_fa_std, shape)
    found = distinct_pairs(fa, std)
    if found is None:
        log_keep, sensitivity = terms(fa, std)
        return (np.arange(fa.size, dtype=np.int64).reshape(shape), np.ascontiguousarray(log_keep).reshape(-1),
                np.ascontiguousarray(sensitivity).reshape(-1), np.ascontiguousarray(std).reshape(-1))
    codes, first_at = found
    log_keep, sensitivity = terms(fa.flat[first_at], std.flat[first_at])
    return codes, log_keep, sensitivity, std.flat[first_at]


def _decoded(codes: np.ndarray, table: np.ndarray, scalar: bool, shape: tuple[int, int]) -> np.ndarray:
    """Every bin's value of a :func:`_false_alarm_codes` table, shape ``shape`` (0-d where
    ``scalar``: one value for all bins)."""
    if scalar:
        return table[0].reshape(())
    if codes.dtype == np.int64:
        return table.reshape(shape)
    return values_of_codes(codes, table)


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
    theta_d, theta_d_std, theta_fa, theta_fa_std = cell_likelihoods(log_q, fa_sensitivity, theta_d, theta_d_std,
                                                                    log_keep)
    return CellMeasurements(cells=cells, detected=detected, theta_d=theta_d, theta_d_std=theta_d_std,
                            theta_fa=theta_fa, theta_fa_std=theta_fa_std, n_bins=n_bins)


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
    scalar_sums = bins.fa_sensitivity_scalar
    detected, log_q, fa_sensitivity, strongest = sums_per_cell(
        cell, cells, counts.size, bins.mask, np.broadcast_to(bins.fa_codes, shape), bins.log_keep_table,
        bins.fa_sensitivity_table, np.broadcast_to(bins.theta_d, shape),
        sum_values=not scalar_sums, strongest_score=not bins.uniform)
    if bins.log_keep_scalar:
        log_q = n_bins * bins.log_keep
    if bins.fa_sensitivity_scalar:
        fa_sensitivity = n_bins * bins.fa_sensitivity
    if bins.uniform:
        theta_d, theta_d_std, log_keep, fa_std = bins.theta_d, bins.theta_d_std, bins.log_keep, bins.theta_fa_std
    else:
        # the strongest bin of each cell: highest theta_d (the last of equals)
        theta_d, theta_d_std = _value(bins.theta_d, strongest), _value(bins.theta_d_std, strongest)
        log_keep, fa_std = bins.false_alarm_values(strongest)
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
    values = (*(np.broadcast_to(v, bins.shape) for v in (bins.mask, bins.informative, bins.theta_d, bins.fa_codes)),
              bins.log_keep_table, bins.fa_sensitivity_table)
    cells, n_bins, detected, log_q, fa_sensitivity, strongest = cells_crossed(
        counts, window, scan.pose.as_array(), reach, half_diagonal, poses, scan.azimuths_rad,
        AzimuthLookup(scan.azimuths_rad), scan.resolution_m, values)
    if cells.size == 0:
        return None
    log_keep, fa_std = bins.false_alarm_values(strongest)
    return _aggregate(cells, detected, n_bins, log_q, fa_sensitivity, _value(bins.theta_d, strongest),
                      _value(bins.theta_d_std, strongest), log_keep, bins.per_cell, fa_std)
