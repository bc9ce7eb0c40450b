"""The compiled pass of :mod:`radarmap.projection` over the cells that hold no bin centre.

It repeats the whole-array arithmetic of ``tests/reference/projection.py`` operation for
operation in float64: the same bearings, the same nearest-azimuth search (numpy's ``%`` on
floats is ``fmod`` corrected to the divisor's sign), the same runs of bins summed in the order
of the bins. The transcendental functions are libm's; numpy may use its own vectorised ones,
which agree to within a few units in the last place.
"""

from __future__ import annotations

import math

import numba
import numpy as np

TWO_PI = 2.0 * np.pi


@numba.njit(cache=True, nogil=True, inline="always")
def _mod(a, b):
    # numpy's float remainder (b > 0): fmod, then the divisor's sign, and zero is +0. Below 3b
    # fmod is a subtraction of b or 2b, both exact (Sterbenz)
    m = abs(a)
    if m < b:
        r = m
    elif m < 2.0 * b:
        r = m - b
    elif m < 3.0 * b:
        r = m - 2.0 * b
    else:
        r = np.fmod(m, b)
    if a < 0.0:
        r = -r
    if r < 0.0:
        r += b
    elif r == 0.0:
        r = 0.0
    return r


@numba.njit(cache=True, nogil=True, inline="always")
def _wrap(angle):
    return _mod(angle + np.pi, TWO_PI) - np.pi


@numba.njit(cache=True, nogil=True, inline="always")
def _wrap_index(i, n):
    # i % n (Python's, non-negative) without a division for i in [-n, 2n)
    if i < 0:
        return i + n if i >= -n else i % n
    if i >= n:
        return i - n if i < 2 * n else i % n
    return i


@numba.njit(cache=True, nogil=True, inline="always")
def _within(dx, dy, limit):
    """``hypot(dx, dy) < limit``, by squares unless the two are within a millionth."""
    square = dx * dx + dy * dy
    if square < limit * limit * (1.0 - 1e-6):
        return True
    if square > limit * limit * (1.0 + 1e-6):
        return False
    return math.hypot(dx, dy) < limit


@numba.njit(cache=True, nogil=True, inline="always")
def _reaches(offset, half_diagonal_m, distance, half_gap):
    """``|offset| + asin(min(h / max(d, h), 1)) > half_gap``, the arcsine only where its bounds
    ``z <= asin(z) <= z / sqrt(1 - z^2)`` leave the answer open."""
    z = min(half_diagonal_m / max(distance, half_diagonal_m), 1.0)
    lower = abs(offset) + z
    if z < 0.5 and lower > half_gap * (1.0 + 1e-9):
        return True
    if z < 0.5 and lower + z * z * z / (2.0 * math.sqrt(1.0 - z * z)) * 1.01 < half_gap * (1.0 - 1e-9):
        return False
    return abs(offset) + math.asin(z) > half_gap


@numba.njit(cache=True, nogil=True)
def _nearest_azimuth(bearing, sorted_rad, order, half_width, step, uniform):
    """The row of the azimuth nearest ``bearing``, and whether the bearing is within its sector
    (``radarmap.geometry.AzimuthLookup``)."""
    n = sorted_rad.size
    b = _mod(bearing, TWO_PI)
    if uniform:
        return order[_wrap_index(np.int64(np.rint((b - sorted_rad[0]) / step)), n)], True
    lo, hi = 0, n                                   # searchsorted, side "left"
    while lo < hi:
        mid = (lo + hi) // 2
        if sorted_rad[mid] < b:
            lo = mid + 1
        else:
            hi = mid
    upper = _wrap_index(lo, n)
    lower = _wrap_index(upper - 1, n)
    d_upper = abs(_wrap(b - sorted_rad[upper]))
    d_lower = abs(_wrap(b - sorted_rad[lower]))
    nearest = upper if d_upper < d_lower else lower
    return order[nearest], min(d_upper, d_lower) <= half_width[nearest]


@numba.njit(cache=True, nogil=True, inline="always")
def _span(a, first, last, n_bins, detected, informative, theta_d, log_keep, fa_sensitivity):
    c, d, q, f = 0.0, 0.0, 0.0, 0.0
    index, top = first, -np.inf
    for k in range(first, last + 1):
        score = -1.0
        if informative[a, k]:
            c += 1.0
            d += detected[a, k]
            q += log_keep[a, k]
            f += fa_sensitivity[a, k]
            score = theta_d[a, k]
        if score > top:
            index, top = k, score
    return c, d, q, f, a * n_bins + index, top


@numba.njit(cache=True, nogil=True, parallel=True)
def _crossed(counts, n_x, n_y, x0, y0, anchor_x, anchor_y, cell_m, scan_pose, reach_m, half_diagonal_m,
             poses, azimuths_rad, sorted_rad, order, rank, gaps, half_width, step, uniform, bin_m,
             detected, informative, theta_d, log_keep, fa_sensitivity,
             n_out, detected_out, log_q_out, fa_out, strongest_out):
    # the row in a function of its own: numba compiles a prange body less well
    for ey in numba.prange(n_y):
        _crossed_row(ey, counts, n_x, x0, y0, anchor_x, anchor_y, cell_m, scan_pose, reach_m, half_diagonal_m,
                     poses, azimuths_rad, sorted_rad, order, rank, gaps, half_width, step, uniform, bin_m,
                     detected, informative, theta_d, log_keep, fa_sensitivity,
                     n_out, detected_out, log_q_out, fa_out, strongest_out)


@numba.njit(cache=True, nogil=True)
def _crossed_row(ey, counts, n_x, x0, y0, anchor_x, anchor_y, cell_m, scan_pose, reach_m, half_diagonal_m,
                 poses, azimuths_rad, sorted_rad, order, rank, gaps, half_width, step, uniform, bin_m,
                 detected, informative, theta_d, log_keep, fa_sensitivity,
                 n_out, detected_out, log_q_out, fa_out, strongest_out):
    n_az, n_bins = detected.shape
    sx, sy, syaw = scan_pose[0], scan_pose[1], scan_pose[2]
    cy = anchor_y + (ey + y0 + 0.5) * cell_m
    for ex in range(n_x):
        cell = ey * n_x + ex
        if counts[cell] != 0:
            continue
        cx = anchor_x + (ex + x0 + 0.5) * cell_m
        if not _within(cx - sx, cy - sy, reach_m):
            continue
        # bearing from the scan pose, then once more from the pose of the azimuth found
        a0, _ = _nearest_azimuth(math.atan2(cy - sy, cx - sx) - syaw, sorted_rad, order, half_width, step, uniform)
        dx, dy = cx - poses[a0, 0], cy - poses[a0, 1]
        bearing = math.atan2(dy, dx)
        a, within = _nearest_azimuth(bearing - poses[a0, 2], sorted_rad, order, half_width, step, uniform)
        if a != a0:
            dx, dy = cx - poses[a, 0], cy - poses[a, 1]
            bearing = math.atan2(dy, dx)
        distance = math.hypot(dx, dy)
        first = np.int64(math.floor(max(distance - half_diagonal_m, 0.0) / bin_m))
        if not within or first >= n_bins:
            continue
        last = min(np.int64(math.floor((distance + half_diagonal_m) / bin_m)), n_bins - 1)
        offset = _wrap(bearing - poses[a, 2] - azimuths_rad[a])
        # the neighbouring beam on the side the cell leans to, if the cell reaches past half-way
        r = rank[a]
        if offset >= 0:
            neighbour, gap = order[_wrap_index(r + 1, n_az)], gaps[r]
        else:
            neighbour, gap = order[_wrap_index(r - 1, n_az)], gaps[_wrap_index(r - 1, n_az)]
        c, d, q, f, best, top = _span(a, first, last, n_bins, detected, informative, theta_d, log_keep,
                                      fa_sensitivity)
        if _reaches(offset, half_diagonal_m, distance, 0.5 * gap):
            c2, d2, q2, f2, best2, top2 = _span(neighbour, first, last, n_bins, detected, informative,
                                                theta_d, log_keep, fa_sensitivity)
            c, d, q, f = c + c2, d + d2, q + q2, f + f2
            if top2 > top:
                best = best2
        n_out[cell], detected_out[cell], log_q_out[cell], fa_out[cell] = c, d > 0, q, f
        strongest_out[cell] = best


def cells_crossed(counts, window, scan_pose, reach_m, half_diagonal_m, poses, azimuths_rad, lookup, bin_m, values):
    """Per window cell holding no bin centre, the sums over the bins of the beams crossing it.

    Parameters
    ----------
    counts : ndarray of int64, shape (n_y * n_x,)
        Bin centres per window cell (cells with any are skipped).
    window : radarmap.projection._Window
    scan_pose : ndarray, shape (3,)
        The scan's pose (x_m, y_m, yaw_rad).
    reach_m : float
        Cells whose centre is this far or farther from the scan pose are skipped.
    half_diagonal_m : float
        Half a cell's diagonal.
    poses : ndarray, shape (n_azimuths, 3)
    azimuths_rad : ndarray, shape (n_azimuths,)
    lookup : radarmap.geometry.AzimuthLookup
    bin_m : float
        Range bin size.
    values : tuple of five ndarrays, shape (n_azimuths, n_bins)
        The bins' decisions, informative flags, ``theta_d``, ``log(1 - theta_fa)`` and
        false-alarm sensitivities (broadcast views allowed).

    Returns
    -------
    cells : ndarray of intp, shape (m,)
        Window cells with at least one informative bin crossing them, ascending.
    n_bins : ndarray of intp, shape (m,)
    detected : ndarray of bool, shape (m,)
    log_q, fa_sensitivity : ndarray of float64, shape (m,)
    strongest : ndarray of int64, shape (m,)
        Flat index of each cell's strongest bin (highest ``theta_d``: the first of equals on a
        beam, the nearest beam's on a tie between beams).
    """
    n_cells = window.n_x * window.n_y
    n = np.zeros(n_cells)
    detected, strongest = np.empty(n_cells, dtype=np.bool_), np.empty(n_cells, dtype=np.int64)
    log_q, fa = np.empty(n_cells), np.empty(n_cells)
    _crossed(counts, window.n_x, window.n_y, window.x0, window.y0, float(window.anchor_m[0]),
             float(window.anchor_m[1]), float(window.resolution_m), np.asarray(scan_pose, dtype=float),
             float(reach_m), float(half_diagonal_m), poses, azimuths_rad, lookup.sorted, lookup.order, lookup.rank,
             lookup.gaps, lookup.half_width, float(lookup.step), lookup.uniform, float(bin_m), *values,
             n, detected, log_q, fa, strongest)
    cells = np.flatnonzero(n)
    return cells, n[cells].astype(np.intp), detected[cells], log_q[cells], fa[cells], strongest[cells]
