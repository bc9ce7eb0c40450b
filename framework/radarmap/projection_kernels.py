"""The compiled passes of :mod:`radarmap.projection` over a scan's bins.

They repeat the whole-array arithmetic of ``tests/reference/projection.py`` bit for bit: the
same float32 bin coordinates, the same truncation to cells, sums over a cell's bins in the
order of the bins (row by row), and the strongest bin of a cell the last of its bins with the
highest ``theta_d``.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, parallel=True)
def _cell_of_bin(cos_heading, sin_heading, ranges, pose_x, pose_y, lo_x, lo_y, n_x, n_y, informative,
                 check_informative, cell):
    # cos/sin_heading: float32 (n_az,), already divided by the cell size; ranges float32 (n_bins,)
    n_az, n_bins = cell.shape
    hi_x, hi_y = lo_x + n_x, lo_y + n_y
    for a in numba.prange(n_az):
        cx, cy, px, py = cos_heading[a], sin_heading[a], pose_x[a], pose_y[a]
        for k in range(n_bins):
            gx = np.float32(cx * ranges[k]) + px
            gy = np.float32(cy * ranges[k]) + py
            if gx >= lo_x and gx < hi_x and gy >= lo_y and gy < hi_y and (
                    not check_informative or informative[a, k]):
                cell[a, k] = (np.int64(gy) - lo_y) * n_x + (np.int64(gx) - lo_x)
            else:
                cell[a, k] = -1


@numba.njit(cache=True, nogil=True)
def _count(cell, counts):
    n_inside = 0
    for c in cell.ravel():
        if c >= 0:
            counts[c] += 1
            n_inside += 1
    return n_inside


@numba.njit(cache=True, nogil=True)
def _accumulate(cell, slot, mask, fa_codes, log_keep, fa_sensitivity, theta_d, sum_values, strongest_score, rows,
                detected, log_q, fa, best, strongest):
    # a beam's consecutive bins often share a cell: its sums stay in registers over the run
    # (the same additions in the same order as going through memory), written back at its end
    n_bins = cell.shape[1]
    for a in range(rows[0], rows[1]):
        s = -1
        hit, q, f, top, index = False, 0.0, 0.0, 0.0, 0
        for k in range(n_bins):
            c = cell[a, k]
            if c < 0:
                continue
            if slot[c] != s:
                if s >= 0:
                    detected[s], best[s], strongest[s] = hit, top, index
                    if sum_values:
                        log_q[s], fa[s] = q, f
                s = slot[c]
                hit, top, index = detected[s], best[s], strongest[s]
                if sum_values:
                    q, f = log_q[s], fa[s]
            hit |= mask[a, k]
            if sum_values:
                code = fa_codes[a, k]
                q += log_keep[code]
                f += fa_sensitivity[code]
            if strongest_score:
                score = theta_d[a, k]
                if score >= top:
                    top = score
                    index = a * n_bins + k
        if s >= 0:
            detected[s], best[s], strongest[s] = hit, top, index
            if sum_values:
                log_q[s], fa[s] = q, f


@numba.njit(cache=True, nogil=True, parallel=True)
def _accumulate_parts(cell, slot, mask, theta_d, strongest_score, bounds, detected, best, strongest):
    # part t takes the rows bounds[t]:bounds[t + 1] into its own row of the outputs (no sums:
    # the sums' arrays are never touched)
    no_codes, unused = np.zeros((1, 1), dtype=np.uint8), np.zeros(1)
    for t in numba.prange(bounds.size - 1):
        _accumulate(cell, slot, mask, no_codes, unused, unused, theta_d, False, strongest_score, bounds[t:t + 2],
                    detected[t], unused, unused, best[t], strongest[t])


@numba.njit(cache=True, nogil=True)
def _merge_parts(detected, best, strongest):
    # in the order of the rows: a later part's bin wins a tie, as in one pass over all rows;
    # strongest -1: the part chose no bin of the cell (it has none there, or only NaN scores)
    for t in range(1, detected.shape[0]):
        for s in range(detected.shape[1]):
            detected[0, s] |= detected[t, s]
            if strongest[t, s] >= 0 and best[t, s] >= best[0, s]:
                best[0, s], strongest[0, s] = best[t, s], strongest[t, s]
    for s in range(detected.shape[1]):
        if strongest[0, s] < 0:
            strongest[0, s] = 0                     # one pass's initial index


def cells_of_bins(cos_heading, sin_heading, ranges, pose_x, pose_y, lo_x, lo_y, n_x, n_y, informative):
    """The window cell of every bin centre, and the bins per cell.

    Parameters
    ----------
    cos_heading, sin_heading : ndarray of float32, shape (n_azimuths,)
        Direction of each beam in the map frame, divided by the cell size.
    ranges : ndarray of float32, shape (n_bins,)
        Bin centre ranges, metres.
    pose_x, pose_y : ndarray of float32, shape (n_azimuths,)
        Each azimuth's sensor position in cells from the window's corner.
    lo_x, lo_y, n_x, n_y : int
        The window.
    informative : ndarray of bool, shape (n_azimuths, n_bins), or None
        Bins left out where False (None: all are informative).

    Returns
    -------
    cell : ndarray of int32 (int64 for a window of 2**31 cells or more), shape (n_azimuths, n_bins)
        Window cell of each bin (row-major in the window), -1 for a bin outside it or left out.
    counts : ndarray of int64, shape (n_y * n_x,)
        Bins per window cell.
    n_inside : int
    """
    shape = (cos_heading.size, ranges.size)
    cell = np.empty(shape, dtype=np.int32 if n_x * n_y < np.iinfo(np.int32).max else np.int64)
    check = informative is not None
    _cell_of_bin(cos_heading, sin_heading, ranges, pose_x, pose_y, lo_x, lo_y, n_x, n_y,
                 informative if check else np.ones((1, 1), dtype=np.bool_), check, cell)
    counts = np.zeros(n_x * n_y, dtype=np.int64)
    n_inside = _count(cell, counts)
    return cell, counts, int(n_inside)


def _slots(cells: np.ndarray, n_cells: int, dtype: type) -> np.ndarray:
    """Per window cell, its index among the occupied ``cells`` (-1 where it is not one)."""
    slot = np.full(n_cells, -1, dtype=dtype)
    slot[cells] = np.arange(cells.size, dtype=dtype)
    return slot


def sums_per_cell(cell, cells, n_cells, mask, fa_codes, log_keep, fa_sensitivity, theta_d, *, sum_values,
                  strongest_score, n_parts=None):
    """Per occupied cell: any detection, the sums of ``log_keep`` and ``fa_sensitivity`` over its
    bins, and its strongest bin.

    Parameters
    ----------
    cell : ndarray of int32 or int64, shape (n_azimuths, n_bins)
        From :func:`cells_of_bins`.
    cells : ndarray of intp, shape (m,)
        The occupied window cells, ascending.
    n_cells : int
        Cells of the window.
    mask, fa_codes, theta_d : ndarray, shape (n_azimuths, n_bins)
        Per-bin decisions, false-alarm codes and ``theta_d`` (broadcast views allowed).
    log_keep, fa_sensitivity : ndarray of float64, shape (n_codes,)
        The false-alarm terms of each code.
    sum_values, strongest_score : bool
        Whether to sum the two false-alarm terms, and to find the strongest bins.
    n_parts : int or None
        Without sums, the rows are split into this many parts, one a thread (None: as many as
        numba's threads); the results do not depend on it.

    Returns
    -------
    detected : ndarray of bool, shape (m,)
    log_q, fa_sensitivity : ndarray of float64, shape (m,)
    strongest : ndarray of int64, shape (m,)
        Flat (row-major) index of each cell's strongest bin.
    """
    slot = _slots(cells, n_cells, np.int32)
    m, n_az = cells.size, cell.shape[0]
    if sum_values:              # sums in the order of the bins: one pass
        detected = np.zeros(m, dtype=np.bool_)
        log_q, fa = np.zeros(m), np.zeros(m)
        best, strongest = np.full(m, -np.inf), np.zeros(m, dtype=np.int64)
        _accumulate(cell, slot, mask, fa_codes, log_keep, fa_sensitivity, theta_d, True, strongest_score,
                    np.array([0, n_az]), detected, log_q, fa, best, strongest)
        return detected, log_q, fa, strongest
    # without sums, any detection and the last strongest bin do not depend on the order of the
    # parts: the rows are split between the threads and the parts merged
    n_parts = max(1, min(numba.get_num_threads() if n_parts is None else n_parts, n_az))
    bounds = np.linspace(0, n_az, n_parts + 1).astype(np.int64)
    detected = np.zeros((n_parts, m), dtype=np.bool_)
    best, strongest = np.full((n_parts, m), -np.inf), np.full((n_parts, m), -1, dtype=np.int64)
    _accumulate_parts(cell, slot, mask, theta_d, strongest_score, bounds, detected, best, strongest)
    _merge_parts(detected, best, strongest)
    return detected[0], np.zeros(m), np.zeros(m), strongest[0]


@numba.njit(cache=True, nogil=True)
def _pair_codes(first_bits, second_bits, codes, first_at):
    n_az, n_bins = codes.shape
    limit = first_at.size
    keys = np.empty((limit, 2), dtype=np.uint64)
    n, code = 0, -1
    for a in range(n_az):
        for k in range(n_bins):
            x, y = first_bits[a, k], second_bits[a, k]
            if code >= 0 and x == keys[code, 0] and y == keys[code, 1]:   # the run goes on
                codes[a, k] = code
                continue
            code = -1
            for j in range(n):
                if x == keys[j, 0] and y == keys[j, 1]:
                    code = j
                    break
            if code < 0:
                if n == limit:
                    return -1
                keys[n, 0], keys[n, 1], first_at[n] = x, y, a * n_bins + k
                code, n = n, n + 1
            codes[a, k] = code
    return n


def distinct_pairs(first, second, limit=64):
    """The distinct pairs ``(first, second)`` of a scan's per-bin values, by their bits.

    Parameters
    ----------
    first, second : ndarray of float64, shape (n_azimuths, n_bins)
        Broadcast views allowed.
    limit : int
        At most this many distinct pairs (at most 255).

    Returns
    -------
    codes : ndarray of uint8, shape (n_azimuths, n_bins)
        Each bin's pair, numbered in order of first appearance (row by row).
    first_at : ndarray of int64, shape (m,)
        Flat (row-major) index of each pair's first bin.
    None where there are more than ``limit`` pairs.
    """
    codes = np.empty(first.shape, dtype=np.uint8)
    first_at = np.empty(min(limit, 255), dtype=np.int64)
    n = _pair_codes(first.view(np.uint64), second.view(np.uint64), codes, first_at)
    return None if n < 0 else (codes, first_at[:n])


@numba.njit(cache=True, nogil=True, parallel=True)
def _decode(codes, table, out):
    n_az, n_bins = codes.shape
    for a in numba.prange(n_az):
        for k in range(n_bins):
            out[a, k] = table[codes[a, k]]


def values_of_codes(codes, table):
    """``table[codes]``, shape of ``codes``: each bin's value of its pair (:func:`distinct_pairs`)."""
    out = np.empty(codes.shape, dtype=table.dtype)
    _decode(codes, table, out)
    return out


@numba.njit(cache=True, nogil=True)
def _measurement_of_bin(cell, slot, out):
    n_az, n_bins = cell.shape
    for a in range(n_az):
        for k in range(n_bins):
            c = cell[a, k]
            out[a, k] = slot[c] if c >= 0 else -1


def measurement_of_bins(cell, cells, n_cells):
    """For every bin, the index of its cell among the occupied ``cells`` (-1 where none).

    Parameters
    ----------
    cell : ndarray of int32 or int64, shape (n_azimuths, n_bins)
        From :func:`cells_of_bins`.
    cells : ndarray of intp, shape (m,)
        The occupied window cells, ascending.
    n_cells : int
        Cells of the window.

    Returns
    -------
    ndarray of int32, shape (n_azimuths, n_bins)
    """
    slot = _slots(cells, n_cells, np.int32)
    out = np.empty(cell.shape, dtype=np.int32)
    _measurement_of_bin(cell, slot, out)
    return out


@numba.njit(cache=True, nogil=True, parallel=True)
def _cell_likelihoods(log_q, fa_sensitivity, theta_d, theta_d_std, log_keep, out_d, out_d_std, out_fa, out_fa_std):
    for i in numba.prange(log_q.size):
        others_keep = math.exp(log_q[i] - log_keep[i])
        out_d[i] = 1.0 - (1.0 - theta_d[i]) * others_keep
        out_d_std[i] = theta_d_std[i] * others_keep
        out_fa[i] = -math.expm1(log_q[i])
        out_fa_std[i] = math.exp(log_q[i]) * fa_sensitivity[i]


def cell_likelihoods(log_q: np.ndarray, fa_sensitivity: np.ndarray, theta_d, theta_d_std, log_keep
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A cell's likelihoods from the sums over its bins and its strongest bin's values (method.md 6).

    ``theta_d = 1 - (1 - theta_d*) exp(log_q - log_keep*)``, its spread ``theta_d_std* exp(log_q -
    log_keep*)``, ``theta_fa = 1 - exp(log_q)`` and its spread ``exp(log_q) fa_sensitivity``; the
    starred values the strongest bin's. The operations of numpy's whole-array expressions, element
    by element, cells in parallel, with libm's ``exp`` and ``expm1``: on this project's machine
    numpy's float64 values bit for bit (tested); where numpy brings vector versions of its own,
    their last bits may differ.

    Parameters
    ----------
    log_q, fa_sensitivity : ndarray of float64, shape (n,)
        Sums over each cell's bins of ``log(1 - theta_fa)`` and of ``theta_fa_std / (1 - theta_fa)``.
    theta_d, theta_d_std, log_keep : float or ndarray of float64, shape (n,)
        The strongest bin's ``theta_d``, its spread and its ``log(1 - theta_fa)``.

    Returns
    -------
    theta_d, theta_d_std, theta_fa, theta_fa_std : ndarray of float64, shape (n,)
    """
    n = log_q.size
    values = [np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)))
              for v in (log_q, fa_sensitivity, theta_d, theta_d_std, log_keep)]
    out = tuple(np.empty(n) for _ in range(4))
    _cell_likelihoods(*values, *out)
    return out
