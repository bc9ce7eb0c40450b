"""The binary Bayes filter's cell update as one numba pass: per cell only the logarithms of its
decision's branch, added and clamped in place. :func:`.binary_bayes.log_likelihood_ratio` is the
same arithmetic in numpy (the tests compare the two bit for bit)."""

from __future__ import annotations

import math

import numba
import numpy as np

from .moment_kernels import CHUNK, MEMO_SLOTS, memo_slot


#: The least logarithm of a likelihood taken (of 1e-300): a theta_d of 1 with a theta_fa of 0
#: gives a finite log-odds step, where -inf and +inf in turn made a cell's log-odds NaN.
LOG_FLOOR = math.log(1e-300)


@numba.njit(cache=True, nogil=True, inline="always")
def _ratio(theta_d, theta_fa, hit):
    if hit:
        return max(math.log(theta_d), LOG_FLOOR) - max(math.log(theta_fa), LOG_FLOOR)
    return max(math.log1p(-theta_d), LOG_FLOOR) - max(math.log1p(-theta_fa), LOG_FLOOR)


@numba.njit(cache=True, nogil=True, parallel=True)
def add_log_likelihood_ratios(log_odds, observations, cells, detected, theta_d, theta_fa, low, high, memo=True):
    """Add every observed cell's log-likelihood ratio to its log-odds, clamp, count the observation.

    A scan's cells have few distinct likelihood pairs (they vary with a cell's bin count), so
    each chunk of cells remembers the last ratio per slot of a small table and reuses it where
    the key is equal: the same number, bit for bit (``memo=False`` always computes).

    Parameters
    ----------
    log_odds : ndarray of float64, shape (n_pool,)
        The store's log-odds layer, updated in place.
    observations : ndarray of int32, shape (n_pool,)
        The store's observation counts, updated in place.
    cells : ndarray of int, shape (n,)
        Distinct flat cells (so that they may be updated in any order and thread).
    detected : ndarray of bool, shape (n,)
    theta_d, theta_fa : ndarray of float64, shape (n,)
        Probabilities of detection given occupied and given empty (any strides, also 0).
    low, high : float
        Clamping bounds in log-odds (-inf and inf for none); NaN passes through, as in ``np.clip``.
    memo : bool

    Returns
    -------
    None
    """
    n_chunks = (cells.size + CHUNK - 1) // CHUNK
    for chunk in numba.prange(n_chunks):
        keys = np.full((MEMO_SLOTS, 3), np.nan)
        ratios = np.empty(MEMO_SLOTS)
        for i in range(chunk * CHUNK, min((chunk + 1) * CHUNK, cells.size)):
            d, fa, hit = theta_d[i], theta_fa[i], detected[i]
            if memo:
                slot = memo_slot(d, fa, hit)
                if keys[slot, 0] == d and keys[slot, 1] == fa and keys[slot, 2] == hit:
                    llr = ratios[slot]
                else:
                    llr = _ratio(d, fa, hit)
                    keys[slot, 0], keys[slot, 1], keys[slot, 2], ratios[slot] = d, fa, hit, llr
            else:
                llr = _ratio(d, fa, hit)
            c = cells[i]
            value = log_odds[c] + llr
            if value < low:
                value = low
            elif value > high:
                value = high
            log_odds[c] = value
            observations[c] += 1
