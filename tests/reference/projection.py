"""The projection's two passes by whole-array numpy, as they were before their compiled kernels."""

from __future__ import annotations

import numba
import numpy as np

from radarmap.geometry import AzimuthLookup
from radarmap.projection import _aggregate, _value
from radarmap.se2 import wrap_angle


def cells_of_bin_centres_reference(scan, poses, bins, window):
    """``radarmap.projection._cells_of_bin_centres`` by whole-array numpy: bincounts in the
    order of the bins, ``np.maximum.at`` for the strongest bin (the last of equals)."""
    n_x, n_y = window.n_x, window.n_y
    inv_res = 1.0 / window.resolution_m
    heading = poses[:, 2] + scan.azimuths_rad
    ranges = scan.ranges_m.astype(np.float32)
    # window coordinates of every bin centre, shape (n_azimuths, n_bins); float32 keeps a
    # thousandth of a cell across any window
    gx = np.multiply.outer((np.cos(heading) * inv_res).astype(np.float32), ranges)
    gx += window.pose_x[:, None]
    gy = np.multiply.outer((np.sin(heading) * inv_res).astype(np.float32), ranges)
    gy += window.pose_y[:, None]
    use = (gx >= window.lo_x) & (gx < window.lo_x + n_x) & (gy >= window.lo_y) & (gy < window.lo_y + n_y)
    n_informative = int(np.count_nonzero(bins.informative))
    if n_informative < bins.informative.size:
        use &= bins.informative
    n_inside = int(np.count_nonzero(use))
    # truncation is floor here: every coordinate kept is non-negative
    flat = (gy[use].astype(np.intp) - window.lo_y) * n_x + (gx[use].astype(np.intp) - window.lo_x)

    n_cells = n_x * n_y
    counts = np.bincount(flat, minlength=n_cells)
    cells = np.flatnonzero(counts)
    n_bins = counts[cells]

    def cell_sum(values: np.ndarray) -> np.ndarray:
        if np.ndim(values) == 0:
            return n_bins * values
        return np.bincount(flat, weights=values[use], minlength=n_cells)[cells]


    detected = np.bincount(flat, weights=bins.mask[use], minlength=n_cells)[cells] > 0
    log_q, fa_sensitivity = cell_sum(bins.log_keep), cell_sum(bins.fa_sensitivity)
    if bins.uniform:
        theta_d, theta_d_std, log_keep, fa_std = bins.theta_d, bins.theta_d_std, bins.log_keep, bins.theta_fa_std
    else:
        # the strongest bin of each cell: highest theta_d (ties share the value, any one will do)
        used = np.flatnonzero(use.ravel())
        score = _value(bins.theta_d, used) * np.ones(used.size)
        best = np.full(n_cells, -1.0)
        np.maximum.at(best, flat, score)
        chosen = np.flatnonzero(score == best[flat])
        representative = np.empty(n_cells, dtype=np.intp)
        representative[flat[chosen]] = chosen
        strongest = used[representative[cells]]
        theta_d, theta_d_std = _value(bins.theta_d, strongest), _value(bins.theta_d_std, strongest)
        log_keep, fa_std = _value(bins.log_keep, strongest), _value(bins.theta_fa_std, strongest)
    aggregated = _aggregate(cells, detected, n_bins, log_q, fa_sensitivity, theta_d, theta_d_std, log_keep,
                            bins.per_cell, fa_std)
    return aggregated, counts, n_inside, n_informative - n_inside


def cells_crossed_by_beams_reference(scan, poses, counts, bins, window):
    """``radarmap.projection._cells_crossed_by_beams`` by whole-array numpy, the runs of bins
    summed by a compiled loop in the order of the bins."""
    if scan.n_azimuths < 2 or window.n_x == 0 or window.n_y == 0:
        return None
    max_range = scan.n_bins * scan.resolution_m
    ey, ex = np.nonzero(counts.reshape(window.n_y, window.n_x) == 0)
    cx, cy = window.centres_m(ex, ey)
    half_diagonal = window.resolution_m * np.sqrt(0.5)
    spread = float(np.max(np.hypot(poses[:, 0] - scan.pose.x_m, poses[:, 1] - scan.pose.y_m)))
    near = np.hypot(cx - scan.pose.x_m, cy - scan.pose.y_m) < max_range + spread + half_diagonal
    cells = (ey * window.n_x + ex)[near]
    cx, cy = cx[near], cy[near]
    if cells.size == 0:
        return None

    lookup = AzimuthLookup(scan.azimuths_rad)
    # bearing from the scan pose, then once more from the pose of the azimuth found
    az = lookup(np.arctan2(cy - scan.pose.y_m, cx - scan.pose.x_m) - scan.pose.yaw_rad)[0]
    az, within = lookup(np.arctan2(cy - poses[az, 1], cx - poses[az, 0]) - poses[az, 2])
    distance = np.hypot(cx - poses[az, 0], cy - poses[az, 1])
    offset = wrap_angle(np.arctan2(cy - poses[az, 1], cx - poses[az, 0]) - poses[az, 2] - scan.azimuths_rad[az])
    # the neighbouring beam on the side the cell leans to, if the cell reaches past half-way
    side = np.where(offset >= 0, 1, -1)
    neighbour, gap = lookup.neighbour(az, side)
    reaches = np.abs(offset) + np.arcsin(np.minimum(half_diagonal / np.maximum(distance, half_diagonal), 1.0)) \
        > 0.5 * gap
    first = np.floor(np.maximum(distance - half_diagonal, 0.0) / scan.resolution_m).astype(np.intp)
    last = np.minimum(np.floor((distance + half_diagonal) / scan.resolution_m).astype(np.intp), scan.n_bins - 1)
    ok = within & (first < scan.n_bins)
    values = [np.broadcast_to(v, bins.shape) for v in (bins.mask, bins.informative, bins.theta_d, bins.log_keep,
                                                       bins.fa_sensitivity)]
    *sums, strongest, score = _span_totals(az[ok], first[ok], last[ok], *values)
    also = np.flatnonzero((ok & reaches)[ok])
    *more, other, other_score = _span_totals(neighbour[ok][also], first[ok][also], last[ok][also], *values)
    for total, extra in zip(sums, more):
        total[also] += extra
    better = other_score > score[also]
    strongest[also[better]] = other[better]
    n_bins, n_detected, log_q, fa_sensitivity = sums
    keep = n_bins > 0
    strongest = strongest[keep]
    return _aggregate(cells[ok][keep], n_detected[keep] > 0, n_bins[keep].astype(np.intp), log_q[keep],
                      fa_sensitivity[keep], _value(bins.theta_d, strongest), _value(bins.theta_d_std, strongest),
                      _value(bins.log_keep, strongest), bins.per_cell, _value(bins.theta_fa_std, strongest))


@numba.njit(cache=True, nogil=True)
def _span_totals(az, first, last, detected, informative, theta_d, log_keep, fa_sensitivity):
    """Per run of bins ``first..last`` (inclusive) of azimuth ``az``, over its informative bins:
    the bin count, detections, the sums of ``log(1 - theta_fa)`` and of the false-alarm
    sensitivities, the flat index of the strongest bin (highest ``theta_d``, the first of equals)
    and its ``theta_d`` (-1 where no bin is informative). Value arrays are (n_azimuths, n_bins)."""
    n_runs, n_bins = az.size, detected.shape[1]
    count, n_detected = np.zeros(n_runs), np.zeros(n_runs)
    log_q, fa = np.zeros(n_runs), np.zeros(n_runs)
    best, best_score = np.empty(n_runs, dtype=np.int64), np.empty(n_runs)
    for r in range(n_runs):
        a = az[r]
        # sums in locals, in the order of the bins (the outputs alias nothing the compiler can see)
        c, d, q, f = 0.0, 0.0, 0.0, 0.0
        index, top = first[r], -np.inf
        for k in range(first[r], last[r] + 1):
            score = -1.0
            if informative[a, k]:
                c += 1.0
                d += detected[a, k]
                q += log_keep[a, k]
                f += fa_sensitivity[a, k]
                score = theta_d[a, k]
            if score > top:
                index, top = k, score
        count[r], n_detected[r], log_q[r], fa[r] = c, d, q, f
        best[r], best_score[r] = a * n_bins + index, top
    return count, n_detected, log_q, fa, best, best_score
