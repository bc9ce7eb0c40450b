"""The ordered statistic of scans with few distinct values, by a sliding histogram.

Navtech scans are 8-bit counts: after the (monotone, per-bin) conversion to power and the noise
model's (monotone, per-bin) whitening, a scan still holds at most 256 distinct values. Ranking
the window by those values' order is then ranking it by a small integer, which a histogram of
the window does in a few operations per bin, whatever the window's length. The value selected
is one of the window's own values, so the statistic equals the sorted-window kernel's
(:func:`radarmap_plugins.detectors.windows.ordered_statistic`) bit for bit.

:func:`quantize` finds the levels in one pass over the scan (a small open-addressing table of
the values' bit patterns) and gives up as soon as there are more than ``max_levels``, so a
floating-point scan costs a fraction of a pass before it goes the sorted-window way.
"""

from __future__ import annotations

import numba
import numpy as np

#: Scans with more distinct values than this are ranked by the sorted-window kernel: the
#: histogram's level pointer would have to step over long runs of empty levels.
MAX_LEVELS = 1024
_TABLE_SIZE = 4 * MAX_LEVELS          # a power of two, at most a quarter full
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


@numba.njit(cache=True, nogil=True)
def _first_seen_codes(bits, max_levels, codes, keys, seen_values_bits):
    # codes[i]: the order in which bits[i] was first seen; -1 as soon as there are too many
    mask = np.uint64(keys.size - 1)
    occupied = np.zeros(keys.size, dtype=np.int32) - 1
    n_levels = 0
    for i in range(bits.size):
        key = bits[i]
        slot = np.int64(((key * _GOLDEN) >> np.uint64(40)) & mask)
        while True:
            level = occupied[slot]
            if level < 0:
                if n_levels == max_levels:
                    return -1
                occupied[slot] = n_levels
                keys[slot] = key
                seen_values_bits[n_levels] = key
                codes[i] = n_levels
                n_levels += 1
                break
            if keys[slot] == key:
                codes[i] = level
                break
            slot = np.int64((np.uint64(slot) + np.uint64(1)) & mask)
    return n_levels


@numba.njit(cache=True, nogil=True)
def _renumber(codes, new_of_old):
    for i in range(codes.size):
        codes[i] = new_of_old[codes[i]]


def quantize(power: np.ndarray, max_levels: int = MAX_LEVELS) -> tuple[np.ndarray, np.ndarray] | None:
    """The scan as level codes into its sorted distinct values, if it has few of them.

    Parameters
    ----------
    power : ndarray of float64, shape (n_azimuths, n_bins)
        Whitened power (any finite values).
    max_levels : int
        Give up above this many distinct values (at most :data:`MAX_LEVELS`).

    Returns
    -------
    (codes, levels) or None
        ``codes``: ndarray of uint16, shape (n_azimuths, n_bins); ``levels``: ndarray of
        float64, shape (n_levels,), ascending, with ``levels[codes] == power`` bit for bit.
        None when the scan has more than ``max_levels`` distinct values.
    """
    max_levels = min(int(max_levels), MAX_LEVELS)
    power = np.ascontiguousarray(power, dtype=np.float64)
    codes = np.empty(power.shape, dtype=np.uint16)
    keys = np.empty(_TABLE_SIZE, dtype=np.uint64)
    seen = np.empty(max_levels, dtype=np.uint64)
    n_levels = _first_seen_codes(power.reshape(-1).view(np.uint64), max_levels, codes.reshape(-1), keys, seen)
    if n_levels < 0:
        return None
    values = seen[:n_levels].view(np.float64)
    order = np.argsort(values, kind="stable")
    new_of_old = np.empty(n_levels, dtype=np.uint16)
    new_of_old[order] = np.arange(n_levels, dtype=np.uint16)
    _renumber(codes.reshape(-1), new_of_old)
    return codes, values[order]


@numba.njit(cache=True, nogil=True, inline="always")
def _settle(hist, below, level, rank):
    # move ``level`` to the ranked value's level: below <= rank < below + hist[level]
    while below > rank:
        level -= 1
        below -= hist[level]
    while below + hist[level] <= rank:
        below += hist[level]
        level += 1
    return below, level


@numba.njit(cache=True, nogil=True)
def _row_by_histogram(codes, n_train, n_guard, rank_index, hist, levels, out):
    # hist counts the window's levels; ``level`` points at the level of the ranked value and
    # ``below`` counts the window's values under it
    n_bins = codes.size
    hist[:] = 0
    below = 0
    level = 0
    for j in range(n_guard + 1, min(n_guard + n_train, n_bins - 1) + 1):
        hist[codes[j]] += 1
    below, level = _settle(hist, below, level, rank_index[0])
    out[0] = levels[level]
    # the interior, where both windows are whole, needs no test of the ends
    first_whole = n_guard + n_train + 1
    last_whole = n_bins - 1 - n_guard - n_train
    for k in range(1, n_bins):
        if first_whole <= k <= last_whole:
            a = codes[k - n_guard - 1]
            b = codes[k - n_guard - n_train - 1]
            c = codes[k + n_guard]
            d = codes[k + n_guard + n_train]
            hist[a] += 1
            hist[b] -= 1
            hist[c] -= 1
            hist[d] += 1
            below += (a < level) - (b < level) - (c < level) + (d < level)
        else:
            enter_lead, leave_lead = k - n_guard - 1, k - n_guard - n_train - 1
            leave_lag, enter_lag = k + n_guard, k + n_guard + n_train
            if enter_lead >= 0:
                v = codes[enter_lead]
                hist[v] += 1
                below += v < level
            if leave_lead >= 0:
                v = codes[leave_lead]
                hist[v] -= 1
                below -= v < level
            if leave_lag <= n_bins - 1:
                v = codes[leave_lag]
                hist[v] -= 1
                below -= v < level
            if enter_lag <= n_bins - 1:
                v = codes[enter_lag]
                hist[v] += 1
                below += v < level
        below, level = _settle(hist, below, level, rank_index[k])
        out[k] = levels[level]


@numba.njit(cache=True, nogil=True, parallel=True)
def _ordered_by_histogram(codes, levels, n_train, n_guard, rank_index, out):
    for a in numba.prange(codes.shape[0]):
        hist = np.empty(levels.size, dtype=np.int32)
        _row_by_histogram(codes[a], n_train, n_guard, rank_index, hist, levels, out[a])


def ordered_statistic_of_levels(codes: np.ndarray, levels: np.ndarray, n_train: int, n_guard: int,
                                rank_index: np.ndarray) -> np.ndarray:
    """The ``rank_index[k] + 1``-th smallest reference cell of every bin, from level codes.

    Parameters
    ----------
    codes : ndarray of uint16, shape (n_azimuths, n_bins)
        Level of every bin, as :func:`quantize` gives it.
    levels : ndarray of float64, shape (n_levels,)
        The levels' values, ascending.
    n_train, n_guard : int
        Reference and guard cells on each side of the cell under test.
    rank_index : ndarray of int, shape (n_bins,)
        0-based rank per bin, below that bin's number of reference cells.

    Returns
    -------
    ndarray of float64, shape (n_azimuths, n_bins)
        The ranked reference cell's value at every bin, in the units of ``levels``. Rows are
        independent: the result is the same for any number of threads.
    """
    out = np.empty(codes.shape, dtype=np.float64)
    _ordered_by_histogram(np.ascontiguousarray(codes), np.ascontiguousarray(levels, dtype=np.float64),
                          n_train, n_guard, np.ascontiguousarray(rank_index, dtype=np.int64), out)
    return out
