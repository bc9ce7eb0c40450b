"""Reference windows along range: their sizes at every bin, their sums and order statistics.

For the cell under test ``k`` the leading cells are ``k - n_guard - n_train .. k - n_guard - 1``
and the lagging cells ``k + n_guard + 1 .. k + n_guard + n_train``; near the ends of the scan the
windows are truncated to the cells that exist (method.md 3.3), never padded or wrapped.

The kernels are compiled with numba: window sums run along the row and are re-summed every
``RESUM`` bins (a cumulative sum over the whole row would lose the small values behind a strong
return), and the ordered statistic keeps the two half windows sorted as they slide. The tests
compare them with plain numpy versions (``tests/reference/cfar.py``) and with brute force.
"""

from __future__ import annotations

import numba
import numpy as np


def window_sizes(n_bins: int, n_train: int, n_guard: int) -> tuple[np.ndarray, np.ndarray]:
    """Number of leading and lagging reference cells of every bin.

    Parameters
    ----------
    n_bins : int
        Range bins per azimuth.
    n_train, n_guard : int
        Reference and guard cells on each side of the cell under test.

    Returns
    -------
    leading, lagging : ndarray of int, shape (n_bins,)
        Cells before and after the cell under test, in [0, n_train].
    """
    k = np.arange(n_bins)
    leading = np.clip(k - n_guard, 0, n_train)
    lagging = np.clip(n_bins - 1 - k - n_guard, 0, n_train)
    return leading, lagging


#: Running window sums are re-summed from scratch this often (bins), which bounds the error a
#: running sum accumulates: it never exceeds a few ulps of the largest value that passed
#: through the window within the last RESUM bins.
RESUM = 32


@numba.njit(cache=True, nogil=True, inline="always")
def step_half_sums(row, k, n_train, n_guard, lead, lag):
    """One row's leading and lagging window sums at bin ``k`` from those at ``k - 1`` (re-summed
    from the row every ``RESUM`` bins, and at bin 0)."""
    n_bins = row.size
    if k % RESUM == 0:
        lead = 0.0
        for j in range(max(k - n_guard - n_train, 0), max(k - n_guard, 0)):
            lead += row[j]
        lag = 0.0
        for j in range(min(k + n_guard + 1, n_bins), min(k + n_guard + n_train + 1, n_bins)):
            lag += row[j]
    else:
        # from bin k - 1 to k each window gains one cell and loses one, where they exist
        if k - n_guard - 1 >= 0:
            lead += row[k - n_guard - 1]
        if k - n_guard - n_train - 1 >= 0:
            lead -= row[k - n_guard - n_train - 1]
        if k + n_guard <= n_bins - 1:
            lag -= row[k + n_guard]
        if k + n_guard + n_train <= n_bins - 1:
            lag += row[k + n_guard + n_train]
    return lead, lag


@numba.njit(cache=True, nogil=True, inline="always")
def _row_half_sums(row, n_train, n_guard, leading, lagging):
    lead = lag = 0.0
    for k in range(row.size):
        lead, lag = step_half_sums(row, k, n_train, n_guard, lead, lag)
        # a running sum of non-negative values may round below zero; the true sum cannot
        leading[k] = max(lead, 0.0)
        lagging[k] = max(lag, 0.0)


@numba.njit(cache=True, nogil=True, parallel=True)
def _half_sums(power, n_train, n_guard, leading, lagging):
    for a in numba.prange(power.shape[0]):
        _row_half_sums(power[a], n_train, n_guard, leading[a], lagging[a])


#: the statistics of :func:`statistic_of_sums`
CELL_AVERAGING, GREATEST_OF, SMALLEST_OF = 0, 1, 2


@numba.njit(cache=True, nogil=True, inline="always")
def statistic_of_sums(lead, lag, kind, n_leading, n_lagging):
    """The CA mean of both halves, or the GO / SO larger / smaller half mean (where one half is
    empty, the other's mean), of one bin from its running sums ``lead`` and ``lag`` (clipped
    at 0) over ``n_leading`` and ``n_lagging`` cells; ``kind`` one of the three above."""
    leading, lagging = max(lead, 0.0), max(lag, 0.0)
    if kind == CELL_AVERAGING:
        return (leading + lagging) / max(n_leading + n_lagging, 1)
    lead_mean = leading / max(n_leading, 1)
    lag_mean = lagging / max(n_lagging, 1)
    # with one half empty (the first and last bins) the other half alone is the statistic
    if n_leading == 0:
        return lag_mean
    if n_lagging == 0:
        return lead_mean
    if kind == GREATEST_OF:
        return max(lead_mean, lag_mean)
    return min(lead_mean, lag_mean)


#: rows whose running sums one thread advances together: independent chains of additions, which
#: the processor overlaps, where one row's sums wait on each addition in turn
ROWS_TOGETHER = 4


@numba.njit(cache=True, nogil=True, parallel=True)
def _half_window_statistic(power, n_train, n_guard, kind, n_leading, n_lagging, out):
    n_az, n_bins = power.shape
    for group in numba.prange((n_az + ROWS_TOGETHER - 1) // ROWS_TOGETHER):
        a = group * ROWS_TOGETHER
        if a + ROWS_TOGETHER <= n_az:
            r0, r1, r2, r3 = power[a], power[a + 1], power[a + 2], power[a + 3]
            o0, o1, o2, o3 = out[a], out[a + 1], out[a + 2], out[a + 3]
            l0 = g0 = l1 = g1 = l2 = g2 = l3 = g3 = 0.0
            for k in range(n_bins):
                l0, g0 = step_half_sums(r0, k, n_train, n_guard, l0, g0)
                l1, g1 = step_half_sums(r1, k, n_train, n_guard, l1, g1)
                l2, g2 = step_half_sums(r2, k, n_train, n_guard, l2, g2)
                l3, g3 = step_half_sums(r3, k, n_train, n_guard, l3, g3)
                nl, ng = n_leading[k], n_lagging[k]
                o0[k] = statistic_of_sums(l0, g0, kind, nl, ng)
                o1[k] = statistic_of_sums(l1, g1, kind, nl, ng)
                o2[k] = statistic_of_sums(l2, g2, kind, nl, ng)
                o3[k] = statistic_of_sums(l3, g3, kind, nl, ng)
        else:
            for b in range(a, n_az):
                row, o = power[b], out[b]
                lead = lag = 0.0
                for k in range(n_bins):
                    lead, lag = step_half_sums(row, k, n_train, n_guard, lead, lag)
                    o[k] = statistic_of_sums(lead, lag, kind, n_leading[k], n_lagging[k])


def half_window_statistic(power: np.ndarray, n_train: int, n_guard: int, kind: int) -> np.ndarray:
    """The CA, GO or SO statistic of every bin, in one pass over the scan.

    Parameters
    ----------
    power : ndarray, shape (n_azimuths, n_bins)
        Whitened power, >= 0.
    n_train, n_guard : int
        Reference and guard cells on each side of the cell under test.
    kind : int
        :data:`CELL_AVERAGING` (the mean of both halves), :data:`GREATEST_OF` or
        :data:`SMALLEST_OF` (the larger or smaller of the two half means; where one half is
        empty, the other's mean).

    Returns
    -------
    ndarray of float64, shape (n_azimuths, n_bins)
        In the units of ``power``; equal bit for bit to the same arithmetic on
        :func:`half_window_sums`. Rows are independent: the same for any number of threads.
    """
    power = np.ascontiguousarray(power, dtype=np.float64)
    n_leading, n_lagging = window_sizes(power.shape[1], n_train, n_guard)
    out = np.empty_like(power)
    _half_window_statistic(power, n_train, n_guard, kind, n_leading, n_lagging, out)
    return out


def half_window_sums(power: np.ndarray, n_train: int, n_guard: int) -> tuple[np.ndarray, np.ndarray]:
    """Sums of the leading and the lagging reference cells of every bin.

    Parameters
    ----------
    power : ndarray, shape (n_azimuths, n_bins)
        Whitened power, >= 0.
    n_train, n_guard : int
        Reference and guard cells on each side of the cell under test.

    Returns
    -------
    leading, lagging : ndarray of float64, shape (n_azimuths, n_bins)
        Sums (not means) over the cells that exist, in the units of ``power``; 0 where a
        side has no cell.
    """
    power = np.ascontiguousarray(power, dtype=np.float64)
    leading, lagging = np.empty_like(power), np.empty_like(power)
    _half_sums(power, n_train, n_guard, leading, lagging)
    return leading, lagging


@numba.njit(cache=True, nogil=True, inline="always")
def _lower_bound(window, m, value):
    # the number of values below ``value``: a branch-free count beats bisection on 20 values
    count = 0
    for j in range(m):
        count += window[j] < value
    return count


@numba.njit(cache=True, nogil=True, inline="always")
def _insert(window, m, value):
    p = _lower_bound(window, m, value)
    for j in range(m, p, -1):
        window[j] = window[j - 1]
    window[p] = value
    return m + 1


@numba.njit(cache=True, nogil=True, inline="always")
def _remove(window, m, value):
    for j in range(_lower_bound(window, m, value), m - 1):
        window[j] = window[j + 1]
    return m - 1


@numba.njit(cache=True, nogil=True, inline="always")
def _replace(window, m, old, new):
    # one pass finds both where ``old`` is and where ``new`` goes
    i, p = 0, 0
    for j in range(m):
        value = window[j]
        i += value < old
        p += value < new
    if p > i:
        for j in range(i, p - 1):
            window[j] = window[j + 1]
        window[p - 1] = new
    else:
        for j in range(i, p, -1):
            window[j] = window[j - 1]
        window[p] = new


@numba.njit(cache=True, nogil=True, inline="always")
def _select(a, na, b, nb, r):
    # the (r + 1)-th smallest of the union of the sorted a[:na] and b[:nb]: the smallest, over
    # the ways of taking i of them from a and r + 1 - i from b, of the larger last one taken
    k = r + 1
    best = np.inf
    for i in range(max(0, k - nb), min(k, na) + 1):
        x = a[i - 1] if i > 0 else -np.inf
        y = b[k - i - 1] if k - i > 0 else -np.inf
        best = min(best, max(x, y))
    return best


@numba.njit(cache=True, nogil=True, parallel=True)
def _ordered(power, n_train, n_guard, rank_index, out):
    # the leading and lagging windows are kept sorted apart (each slides by one cell per bin,
    # so each update moves half as many values as one window of both would); the ranked value
    # is then selected from the two
    n_az, n_bins = power.shape
    for a in numba.prange(n_az):
        lead = np.empty(n_train + 1)
        lag = np.empty(n_train + 1)
        row = power[a]
        na, nb = 0, 0
        for j in range(n_guard + 1, min(n_guard + n_train, n_bins - 1) + 1):
            nb = _insert(lag, nb, row[j])
        out[a, 0] = _select(lead, na, lag, nb, rank_index[0])
        for k in range(1, n_bins):
            enter_lead, leave_lead = k - n_guard - 1, k - n_guard - n_train - 1
            leave_lag, enter_lag = k + n_guard, k + n_guard + n_train
            if enter_lead >= 0:
                if leave_lead >= 0:
                    _replace(lead, na, row[leave_lead], row[enter_lead])
                else:
                    na = _insert(lead, na, row[enter_lead])
            if leave_lag <= n_bins - 1:
                if enter_lag <= n_bins - 1:
                    _replace(lag, nb, row[leave_lag], row[enter_lag])
                else:
                    nb = _remove(lag, nb, row[leave_lag])
            out[a, k] = _select(lead, na, lag, nb, rank_index[k])


def ordered_statistic(power: np.ndarray, n_train: int, n_guard: int, rank_index: np.ndarray) -> np.ndarray:
    """The ``rank_index[k] + 1``-th smallest reference cell of every bin ``k``.

    Parameters
    ----------
    power : ndarray, shape (n_azimuths, n_bins)
        Whitened power.
    n_train, n_guard : int
        Reference and guard cells on each side of the cell under test.
    rank_index : ndarray of int, shape (n_bins,)
        0-based rank per bin, below that bin's number of reference cells.

    Returns
    -------
    ndarray of float64, shape (n_azimuths, n_bins)
        The ranked reference cell of every bin, in the units of ``power``.
    """
    power = np.ascontiguousarray(power, dtype=np.float64)
    out = np.empty_like(power)
    _ordered(power, n_train, n_guard, np.ascontiguousarray(rank_index, dtype=np.int64), out)
    return out

