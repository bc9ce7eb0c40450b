"""The projection's bin-centre pass by whole-array numpy (as it was before its compiled kernels)."""

from __future__ import annotations

import numpy as np

from radarmap.projection import _aggregate, _value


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
