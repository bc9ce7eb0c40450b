"""The compiled pass of :mod:`radarmap.projection` over the cells that hold no bin centre.

It gives what the whole-array arithmetic of ``tests/reference/projection.py`` gives, bit for
bit: the same nearest azimuths, bins and neighbours, the same runs of bins summed in the order
of the bins. Those are discrete decisions of bearings and distances, which it takes first from
cheaper ones (a polynomial arctangent within 1e-7 rad, a square root of the sum of squares),
keeping each only where it clears its boundary by ten times that error; the rest it takes
operation for operation as the reference does (numpy's ``%`` on floats is ``fmod`` corrected
to the divisor's sign; libm's ``atan2`` and ``hypot``, as numpy's, to within a few units in
the last place where numpy vectorises its own).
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
def _arcsine_bounds(offset, half_diagonal_m, distance):
    """``z = min(h / max(d, h), 1)`` and bounds on ``|offset| + asin(z)`` from
    ``z <= asin(z) <= z + z^3 / (2 sqrt(1 - z^2))`` (with 1 % to spare; for z < 1/2)."""
    z = min(half_diagonal_m / max(distance, half_diagonal_m), 1.0)
    lower = abs(offset) + z
    if not z < 0.5:
        return z, lower, np.inf
    return z, lower, lower + z * z * z / (2.0 * math.sqrt(1.0 - z * z)) * 1.01


@numba.njit(cache=True, nogil=True, inline="always")
def _reaches(offset, half_diagonal_m, distance, half_gap, dx, dy):
    """``|offset| + asin(min(h / max(d, h), 1)) > half_gap`` with ``d = hypot(dx, dy)``, the
    arcsine only where :func:`_arcsine_bounds` leave the answer open;
    ``distance`` may be ``d`` to within a few units in the last place (the bounds' margins hold
    for both), and is computed again by ``hypot`` where they do not decide."""
    z, lower, upper = _arcsine_bounds(offset, half_diagonal_m, distance)
    if z < 0.5 and lower > half_gap * (1.0 + 1e-9):
        return True
    if upper < half_gap * (1.0 - 1e-9):
        return False
    z = min(half_diagonal_m / max(math.hypot(dx, dy), half_diagonal_m), 1.0)
    return abs(offset) + math.asin(z) > half_gap


@numba.njit(cache=True, nogil=True, inline="always")
def _bin_span(dx, dy, half_diagonal_m, bin_m, per_bin):
    """``floor(max(d - h, 0) / bin_m)``, ``floor((d + h) / bin_m)`` and ``d`` for the distance
    ``d = hypot(dx, dy)``: from the square root of the sum of squares (within a few units in the
    last place of ``hypot``) times ``per_bin = 1 / bin_m`` where both quotients are farther from
    an integer than 1e-9 and 4e-15 of themselves, else from ``hypot`` and the division. The
    floors are those of ``hypot`` and the division either way."""
    distance = math.sqrt(dx * dx + dy * dy)
    near = max(distance - half_diagonal_m, 0.0) * per_bin
    far = (distance + half_diagonal_m) * per_bin
    first, last = math.floor(near), math.floor(far)
    # the two distances, and a product for a quotient, differ by a few units in the last place:
    # at most ~1e-15 of the quotients
    margin = 1e-9 + 4e-15 * far
    if ((near == 0.0 or margin < near - first < 1.0 - margin) and margin < far - last < 1.0 - margin):
        return np.int64(first), np.int64(last), distance
    distance = math.hypot(dx, dy)
    return (np.int64(math.floor(max(distance - half_diagonal_m, 0.0) / bin_m)),
            np.int64(math.floor((distance + half_diagonal_m) / bin_m)), distance)


#: A bound on ``|_atan2_near(y, x) - atan2(y, x)|`` (tested; the fit's own error is 8.9e-8),
#: and the margin by which a decision taken from it must clear its boundary to stand.
ATAN2_NEAR_RAD = 1e-7
_SURE_RAD = 1e-6
#: Near bearings only where every yaw and azimuth is below this (their spacing of floats,
#: 2.3e-10 rad, then keeps the subtractions' rounding far inside the margin)
NEAR_ANGLES_BELOW_RAD = 2.0 ** 20
# atan(t) / t as a polynomial in t^2 on [0, 1]: a Chebyshev least-squares fit of degree 7
_ATAN = (0.9999999581994904, -0.3333230282729243, 0.19973681152878803, -0.14040136836816527,
         0.09967915929861605, -0.060218991621391146, 0.024756665611357573, -0.0048311311869978)


@numba.njit(cache=True, nogil=True, inline="always")
def _atan2_near(y, x):
    """``atan2(y, x)`` to within :data:`ATAN2_NEAR_RAD` (NaN at the origin, for a NaN argument
    and for two infinite ones), cheaper than libm's: for decisions taken only where they clear
    their boundaries by more."""
    ax, ay = abs(x), abs(y)
    big = max(ax, ay)
    if not big > 0.0 or math.isnan(x) or math.isnan(y):
        return math.nan
    t = min(ax, ay) / big
    u = t * t
    u2 = u * u
    p = t * ((_ATAN[0] + _ATAN[1] * u) + u2 * (_ATAN[2] + _ATAN[3] * u)
             + u2 * u2 * ((_ATAN[4] + _ATAN[5] * u) + u2 * (_ATAN[6] + _ATAN[7] * u)))
    if ay > ax:
        p = 0.5 * np.pi - p
    if x < 0.0:
        p = np.pi - p
    return -p if y < 0.0 else p


@numba.njit(cache=True, nogil=True, inline="always")
def _sure_uniform_row(bearing, first_rad, per_step, n):
    """The position (in the lookup's sorted order) of the uniform azimuth nearest ``bearing``,
    as :func:`_nearest_azimuth` finds it from the exact bearing, given ``bearing`` within
    :data:`ATAN2_NEAR_RAD` of that (``per_step``: one over the azimuth step); -1 where that
    margin could change it."""
    b = _mod(bearing, TWO_PI)
    if not _SURE_RAD < b < TWO_PI - _SURE_RAD:
        return -1
    u = (b - first_rad) * per_step
    k = np.rint(u)
    if not abs(u - k) < 0.5 - _SURE_RAD * per_step:
        return -1
    return _wrap_index(np.int64(k), n)


@numba.njit(cache=True, nogil=True, inline="always")
def _sure_reaches(offset, half_diagonal_m, distance, half_gap):
    """:func:`_reaches` (1 or 0) for an ``offset`` within :data:`ATAN2_NEAR_RAD` of the exact
    one, by its bounds cleared by :data:`_SURE_RAD`; -1 where they are not."""
    z, lower, upper = _arcsine_bounds(offset, half_diagonal_m, distance)
    if not z < 0.5:
        return -1
    if lower > half_gap + _SURE_RAD:
        return 1
    if upper < half_gap - _SURE_RAD:
        return 0
    return -1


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
def _span(a, first, last, n_bins, detected, informative, theta_d, fa_codes, log_keep, fa_sensitivity):
    c, d, q, f = 0.0, 0.0, 0.0, 0.0
    index, top = first, -np.inf
    for k in range(first, last + 1):
        score = -1.0
        if informative[a, k]:
            c += 1.0
            d += detected[a, k]
            code = fa_codes[a, k]
            q += log_keep[code]
            f += fa_sensitivity[code]
            score = theta_d[a, k]
        if score > top:
            index, top = k, score
    return c, d, q, f, a * n_bins + index, top


@numba.njit(cache=True, nogil=True, parallel=True)
def _crossed(counts, n_x, n_y, x0, y0, anchor_x, anchor_y, cell_m, scan_pose, reach_m, half_diagonal_m,
             poses, azimuths_rad, sorted_rad, order, rank, gaps, half_width, step, uniform, bin_m,
             detected, informative, theta_d, fa_codes, log_keep, fa_sensitivity, near_bearings,
             cell_out, n_out, detected_out, log_q_out, fa_out, strongest_out, found):
    # each row's cells go to the start of the row's own stretch of the outputs, ``found[ey]``
    # of them; the row in a function of its own: numba compiles a prange body less well
    for ey in numba.prange(n_y):
        found[ey] = _crossed_row(ey, counts, n_x, x0, y0, anchor_x, anchor_y, cell_m, scan_pose, reach_m,
                                 half_diagonal_m, poses, azimuths_rad, sorted_rad, order, rank, gaps, half_width,
                                 step, uniform, bin_m, detected, informative, theta_d, fa_codes, log_keep,
                                 fa_sensitivity, near_bearings, cell_out, n_out, detected_out, log_q_out, fa_out,
                                 strongest_out)


@numba.njit(cache=True, nogil=True, parallel=True)
def _gather_rows(n_x, found, starts, cell_in, n_in, detected_in, log_q_in, fa_in, strongest_in,
                 cells, n_bins, detected, log_q, fa, strongest):
    for ey in numba.prange(found.size):
        for j in range(found[ey]):
            i, o = ey * n_x + j, starts[ey] + j
            cells[o], n_bins[o], detected[o] = cell_in[i], n_in[i], detected_in[i]
            log_q[o], fa[o], strongest[o] = log_q_in[i], fa_in[i], strongest_in[i]


@numba.njit(cache=True, nogil=True)
def _crossed_row(ey, counts, n_x, x0, y0, anchor_x, anchor_y, cell_m, scan_pose, reach_m, half_diagonal_m,
                 poses, azimuths_rad, sorted_rad, order, rank, gaps, half_width, step, uniform, bin_m,
                 detected, informative, theta_d, fa_codes, log_keep, fa_sensitivity, near_bearings,
                 cell_out, n_out, detected_out, log_q_out, fa_out, strongest_out):
    n_az, n_bins = detected.shape
    out = ey * n_x
    per_step, per_bin = 1.0 / step, 1.0 / bin_m
    sx, sy, syaw = scan_pose[0], scan_pose[1], scan_pose[2]
    cy = anchor_y + (ey + y0 + 0.5) * cell_m
    for ex in range(n_x):
        cell = ey * n_x + ex
        if counts[cell] != 0:
            continue
        cx = anchor_x + (ex + x0 + 0.5) * cell_m
        if not _within(cx - sx, cy - sy, reach_m):
            continue
        # bearing from the scan pose, then once more from the pose of the azimuth found; the
        # bearings first by _atan2_near, by libm's atan2 where a decision is too close to call
        a = -1
        if near_bearings:
            a0 = _sure_uniform_row(_atan2_near(cy - sy, cx - sx) - syaw, sorted_rad[0], per_step, n_az)
            if a0 >= 0:
                a0 = order[a0]
                dx, dy = cx - poses[a0, 0], cy - poses[a0, 1]
                bearing = _atan2_near(dy, dx)
                a = _sure_uniform_row(bearing - poses[a0, 2], sorted_rad[0], per_step, n_az)
                if a >= 0:
                    a = order[a]
                    if a != a0:
                        dx, dy = cx - poses[a, 0], cy - poses[a, 1]
                        bearing = _atan2_near(dy, dx)
        exact = a < 0
        within = True
        if exact:
            a0, _ = _nearest_azimuth(math.atan2(cy - sy, cx - sx) - syaw, sorted_rad, order, half_width, step,
                                     uniform)
            dx, dy = cx - poses[a0, 0], cy - poses[a0, 1]
            bearing = math.atan2(dy, dx)
            a, within = _nearest_azimuth(bearing - poses[a0, 2], sorted_rad, order, half_width, step, uniform)
            if a != a0:
                dx, dy = cx - poses[a, 0], cy - poses[a, 1]
                bearing = math.atan2(dy, dx)
        first, last, distance = _bin_span(dx, dy, half_diagonal_m, bin_m, per_bin)
        if not within or first >= n_bins:
            continue
        last = min(last, n_bins - 1)
        offset = _wrap(bearing - poses[a, 2] - azimuths_rad[a])
        if not exact and not _SURE_RAD < abs(offset) < 1.0:
            exact = True
            offset = _wrap(math.atan2(dy, dx) - poses[a, 2] - azimuths_rad[a])
        # the neighbouring beam on the side the cell leans to, if the cell reaches past half-way
        r = rank[a]
        if offset >= 0:
            neighbour, gap = order[_wrap_index(r + 1, n_az)], gaps[r]
        else:
            neighbour, gap = order[_wrap_index(r - 1, n_az)], gaps[_wrap_index(r - 1, n_az)]
        reaches = -1 if exact else _sure_reaches(offset, half_diagonal_m, distance, 0.5 * gap)
        if reaches < 0:
            if not exact:
                offset = _wrap(math.atan2(dy, dx) - poses[a, 2] - azimuths_rad[a])
            reaches = _reaches(offset, half_diagonal_m, distance, 0.5 * gap, dx, dy)
        c, d, q, f, best, top = _span(a, first, last, n_bins, detected, informative, theta_d, fa_codes,
                                      log_keep, fa_sensitivity)
        if reaches:
            c2, d2, q2, f2, best2, top2 = _span(neighbour, first, last, n_bins, detected, informative,
                                                theta_d, fa_codes, log_keep, fa_sensitivity)
            c, d, q, f = c + c2, d + d2, q + q2, f + f2
            if top2 > top:
                best = best2
        if c == 0.0:
            continue
        cell_out[out], n_out[out], detected_out[out], log_q_out[out], fa_out[out] = cell, np.intp(c), d > 0, q, f
        strongest_out[out] = best
        out += 1
    return out - ey * n_x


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
    values : tuple of six ndarrays
        The bins' decisions, informative flags, ``theta_d`` and false-alarm codes, shape
        (n_azimuths, n_bins) (broadcast views allowed), and the codes' tables of
        ``log(1 - theta_fa)`` and false-alarm sensitivities (``radarmap.projection._BinValues``).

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
    cell_in, n_in = np.empty(n_cells, dtype=np.intp), np.empty(n_cells, dtype=np.intp)
    detected_in, strongest_in = np.empty(n_cells, dtype=np.bool_), np.empty(n_cells, dtype=np.int64)
    log_q_in, fa_in = np.empty(n_cells), np.empty(n_cells)
    found = np.empty(window.n_y, dtype=np.int64)
    # near bearings for uniform azimuths, and angles whose subtraction rounds far below the margin
    angles = np.abs(np.concatenate([poses[:, 2], azimuths_rad, np.asarray(scan_pose, dtype=float)[2:3]]))
    near_bearings = bool(lookup.uniform and np.all(angles < NEAR_ANGLES_BELOW_RAD))
    _crossed(counts, window.n_x, window.n_y, window.x0, window.y0, float(window.anchor_m[0]),
             float(window.anchor_m[1]), float(window.resolution_m), np.asarray(scan_pose, dtype=float),
             float(reach_m), float(half_diagonal_m), poses, azimuths_rad, lookup.sorted, lookup.order, lookup.rank,
             lookup.gaps, lookup.half_width, float(lookup.step), lookup.uniform, float(bin_m), *values,
             near_bearings, cell_in, n_in, detected_in, log_q_in, fa_in, strongest_in, found)
    starts = np.concatenate([[0], np.cumsum(found)[:-1]]).astype(np.int64)
    m = int(found.sum())
    cells, n_bins = np.empty(m, dtype=np.intp), np.empty(m, dtype=np.intp)
    detected, strongest = np.empty(m, dtype=np.bool_), np.empty(m, dtype=np.int64)
    log_q, fa = np.empty(m), np.empty(m)
    _gather_rows(window.n_x, found, starts, cell_in, n_in, detected_in, log_q_in, fa_in, strongest_in,
                 cells, n_bins, detected, log_q, fa, strongest)
    return cells, n_bins, detected, log_q, fa, strongest
