"""The moment filter's cell update as one numba pass; :mod:`.moment` holds the same formulas in
numpy (the tests' reference update, ``tests/reference/moment.py``, is built from them).

Per cell it needs the truncated Gaussian's mean and variance (two ``erfc``, two ``exp``), two
logarithms, and, only where ``theta_fa`` is uncertain, digamma and trigamma, which ``math``
lacks: they are computed by the recurrence up to 10 and the asymptotic series (Abramowitz and
Stegun 6.3.18 and 6.4.12), relative error below 1e-12 there.
"""

from __future__ import annotations

import math

import numba
import numpy as np

TINY = 1e-12
MEMO_SLOTS = 64                 # a power of two
CHUNK = 4096
_SQRT2 = math.sqrt(2.0)
_SQRT2PI = math.sqrt(2.0 * math.pi)


@numba.njit(cache=True, nogil=True, inline="always")
def digamma(x):
    """The digamma function psi(x).

    Parameters
    ----------
    x : float
        > 0.

    Returns
    -------
    float
        psi(x), to about 1e-12 (see the module docstring).
    """
    shift = 0.0
    while x < 10.0:
        shift -= 1.0 / x
        x += 1.0
    inv2 = 1.0 / (x * x)
    series = inv2 * (1.0 / 12.0 - inv2 * (1.0 / 120.0 - inv2 * (1.0 / 252.0 - inv2 * (1.0 / 240.0 - inv2 / 132.0))))
    return shift + math.log(x) - 0.5 / x - series


@numba.njit(cache=True, nogil=True, inline="always")
def trigamma(x):
    """The trigamma function psi'(x).

    Parameters
    ----------
    x : float
        > 0.

    Returns
    -------
    float
        psi'(x), to about 1e-12 (see the module docstring).
    """
    shift = 0.0
    while x < 10.0:
        shift += 1.0 / (x * x)
        x += 1.0
    inv = 1.0 / x
    inv2 = inv * inv
    series = inv + 0.5 * inv2 + inv * inv2 * (1.0 / 6.0 - inv2 * (1.0 / 30.0 - inv2 * (1.0 / 42.0 - inv2 * (1.0 / 30.0 - inv2 * 5.0 / 66.0))))
    return shift + series


@numba.njit(cache=True, nogil=True, inline="always")
def _log_gaussian(m, s2, log_m, tilted):
    """Mean and variance of log X (X of mean m, variance s2, or tilted by itself); the series of
    :func:`.moment.log_moments_gaussian`. ``log_m`` is log(max(m, TINY)), which the caller has."""
    m = max(m, TINY)
    if tilted:
        r = s2 / (m * m)
        m, s2 = m * (1.0 + r), max(s2 - s2 * r, 0.0)
        # log(m (1 + r)), with log1p's series where r is small (error below r^4 / 4)
        log_m += r * (1.0 - r * (0.5 - r / 3.0)) if r < 1e-4 else math.log1p(r)
    c2 = min(s2 / (m * m), 0.25)
    return log_m - c2 / 2.0 - 0.75 * c2 * c2, c2 + 2.5 * c2 * c2


@numba.njit(cache=True, nogil=True, inline="always")
def _log_beta(mean, std, log_mean, tilted):
    """Mean and variance of log Y, Y ~ Beta of that mean and std (or tilted: Beta(a + 1, b));
    a fixed Y, of logarithm ``log_mean``, where ``std`` is 0, its square underflows, or the mean
    is 0 or 1 (no Beta has it with a spread), as the particle filter takes them."""
    if std <= 0.0 or std * std <= 0.0 or mean * (1.0 - mean) <= 0.0:
        return log_mean, 0.0
    common = max(mean * (1.0 - mean) / (std * std) - 1.0, TINY)
    a, b = mean * common + (1.0 if tilted else 0.0), (1.0 - mean) * common
    return digamma(a) - digamma(a + b), trigamma(a) - trigamma(a + b)


@numba.njit(cache=True, nogil=True, inline="always")
def _density(x):
    """The standard normal density; 0 beyond 40 standard deviations, where it underflows anyway."""
    return math.exp(-0.5 * x * x) / _SQRT2PI if abs(x) < 40.0 else 0.0


@numba.njit(cache=True, nogil=True, inline="always")
def _upper_cdf(b):
    """Phi(b) for b >= 0, 1 to the last bit beyond 9 (1 - Phi(9) = 1.1e-19)."""
    return 1.0 if b > 9.0 else 0.5 * math.erfc(-b / _SQRT2)


@numba.njit(cache=True, nogil=True, inline="always")
def _lower_cdf(a):
    """Phi(a) for a <= 0, below 1e-300 beyond -37."""
    return 0.0 if a < -37.0 else 0.5 * math.erfc(-a / _SQRT2)


@numba.njit(cache=True, nogil=True)
def _detection_terms(theta_d, theta_d_std, hit):
    """``log E[X]`` and the tilted (occupied) and plain (empty) mean and variance of ``log X``,
    for ``X`` the likelihood of the decision under occupancy: ``theta_d`` (or ``1 - theta_d``
    for a miss), a Gaussian truncated to [0, 1]."""
    m = min(max(theta_d, 0.0), 1.0)
    s = theta_d_std
    if s > 0.0:
        a, b = -m / s, (1.0 - m) / s
        mass = max(_upper_cdf(b) - _lower_cdf(a), TINY)
        pa, pb = _density(a), _density(b)
        ratio = (pa - pb) / mass
        expected_d = m + s * ratio
        var_d = max(s * s * (1.0 + (a * pa - b * pb) / mass - ratio * ratio), 0.0)
    else:
        expected_d, var_d = m, 0.0
    x_mean = expected_d if hit else 1.0 - expected_d
    log_x = math.log(max(x_mean, TINY))
    xo_mean, xo_var = _log_gaussian(x_mean, var_d, log_x, True)
    xe_mean, xe_var = _log_gaussian(x_mean, var_d, log_x, False)
    return log_x, xo_mean, xo_var, xe_mean, xe_var


@numba.njit(cache=True, nogil=True)
def _false_alarm_terms(theta_fa, theta_fa_std, hit):
    """``log E[Y]`` and the plain (occupied) and tilted (empty) mean and variance of ``log Y``,
    for ``Y`` the likelihood of the decision under emptiness, a Beta of mean ``theta_fa`` (or
    ``1 - theta_fa`` for a miss)."""
    y_mean = theta_fa if hit else 1.0 - theta_fa
    log_y = math.log(max(y_mean, TINY))
    yo_mean, yo_var = _log_beta(y_mean, theta_fa_std, log_y, False)
    ye_mean, ye_var = _log_beta(y_mean, theta_fa_std, log_y, True)
    return log_y, yo_mean, yo_var, ye_mean, ye_var


@numba.njit(cache=True, nogil=True, inline="always")
def memo_slot(x, y, hit):
    """A slot of the memo for the key ``(x, y, hit)``: any slot would do, the key is compared;
    ``hit`` picks the slot's parity."""
    h = (x * 7919.0 + y * 104729.0) * 65536.0
    if not abs(h) < 1e15:                          # NaN, infinities
        return 0
    i = np.int64(h)
    return ((i ^ (i >> 11)) * 2 + np.int64(hit)) & (MEMO_SLOTS - 1)


@numba.njit(cache=True, nogil=True, inline="always")
def _remembered(memo_keys, memo_values, x, y, hit, terms):
    slot = memo_slot(x, y, hit)
    if memo_keys[slot, 0] == x and memo_keys[slot, 1] == y and memo_keys[slot, 2] == hit:
        v = memo_values[slot]
        return v[0], v[1], v[2], v[3], v[4]
    r = terms(x, y, hit)
    memo_keys[slot, 0], memo_keys[slot, 1], memo_keys[slot, 2] = x, y, hit
    for i in range(5):
        memo_values[slot, i] = r[i]
    return r


@numba.njit(cache=True, nogil=True, parallel=True)
def moment_update(log_odds, mean_occupied, var_occupied, mean_empty, var_empty, observations,
                  cells, detected, theta_d, theta_d_std, theta_fa, theta_fa_std, memo=True):
    """Add one scan's terms to the per-cell sums in place.

    A cell's terms depend on its decision and its two likelihoods' means and deviations only;
    a scan has few distinct ones (they vary with a cell's bin count), so each chunk of cells
    remembers the last terms per slot of a small table and reuses them where the key is equal
    (the same numbers, bit for bit, as computing them again; ``memo=False`` always does).

    Parameters
    ----------
    log_odds, mean_occupied, var_occupied, mean_empty, var_empty : ndarray of float64, shape (n_cells,)
        The filter's per-cell sums (:class:`.moment.MomentFilter`), updated in place.
    observations : ndarray of int, shape (n_cells,)
        Updates per cell, incremented in place.
    cells : ndarray of int64, shape (n,)
        Distinct flat indices of the observed cells.
    detected : ndarray of bool, shape (n,)
        The cells' decisions.
    theta_d, theta_d_std : ndarray of float64, shape (n,)
        Mean and standard deviation of the Gaussian of theta_d (truncated to [0, 1]), broadcast
        by the caller.
    theta_fa, theta_fa_std : ndarray of float64, shape (n,)
        Mean and standard deviation of the Beta of theta_fa.
    memo : bool

    Returns
    -------
    None
    """
    n_chunks = (cells.size + CHUNK - 1) // CHUNK
    # the cells are distinct: each iteration writes its own cell, in any order and thread
    for chunk in numba.prange(n_chunks):
        d_keys, fa_keys = np.full((MEMO_SLOTS, 3), np.nan), np.full((MEMO_SLOTS, 3), np.nan)
        d_values, fa_values = np.empty((MEMO_SLOTS, 5)), np.empty((MEMO_SLOTS, 5))
        for k in range(chunk * CHUNK, min((chunk + 1) * CHUNK, cells.size)):
            c = cells[k]
            hit = detected[k]
            if memo:
                log_x, xo_mean, xo_var, xe_mean, xe_var = _remembered(d_keys, d_values, theta_d[k], theta_d_std[k],
                                                                      hit, _detection_terms)
                log_y, yo_mean, yo_var, ye_mean, ye_var = _remembered(fa_keys, fa_values, theta_fa[k],
                                                                      theta_fa_std[k], hit, _false_alarm_terms)
            else:
                log_x, xo_mean, xo_var, xe_mean, xe_var = _detection_terms(theta_d[k], theta_d_std[k], hit)
                log_y, yo_mean, yo_var, ye_mean, ye_var = _false_alarm_terms(theta_fa[k], theta_fa_std[k], hit)
            log_odds[c] += log_x - log_y
            mean_occupied[c] += xo_mean - yo_mean
            var_occupied[c] += xo_var + yo_var
            mean_empty[c] += xe_mean - ye_mean
            var_empty[c] += xe_var + ye_var
            observations[c] += 1


@numba.njit(cache=True, nogil=True, inline="always")
def _expit(x):
    # scipy.special.expit's formula, which gives its bits (libm's exp both)
    return 1.0 / (1.0 + math.exp(-x))


@numba.njit(cache=True, nogil=True, inline="always")
def _pairwise_sum(terms, n):
    """numpy's sum of a contiguous run of ``n`` floats, in its order: below 8 in turn; else eight
    accumulators over the multiple of 8, added as a tree, then the rest in turn."""
    if n < 8:
        total = 0.0
        for i in range(n):
            total += terms[i]
        return total
    r0, r1, r2, r3 = terms[0], terms[1], terms[2], terms[3]
    r4, r5, r6, r7 = terms[4], terms[5], terms[6], terms[7]
    i = 8
    while i < n - (n % 8):
        r0 += terms[i]
        r1 += terms[i + 1]
        r2 += terms[i + 2]
        r3 += terms[i + 3]
        r4 += terms[i + 4]
        r5 += terms[i + 5]
        r6 += terms[i + 6]
        r7 += terms[i + 7]
        i += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        total += terms[i]
        i += 1
    return total


@numba.njit(cache=True, nogil=True, parallel=True)
def sigmoid_moments_compiled(location, variance, nodes, weights):
    """``E[sigma(X)]`` and ``E[sigma(X)^2]`` for ``X ~ N(location, variance)`` by Gauss-Hermite:
    :func:`.moment.sigmoid_moments`'s arithmetic in its order, bit for bit, per cell.

    Parameters
    ----------
    location, variance : ndarray of float64, shape (n,)
    nodes, weights : ndarray of float64, shape (h,)
        The probabilists' Hermite nodes and their weights normalised to sum to one.

    Returns
    -------
    first, second : ndarray of float64, shape (n,)
    """
    n, h = location.size, nodes.size
    first, second = np.empty(n), np.empty(n)
    for chunk in numba.prange((n + CHUNK - 1) // CHUNK):
        terms, squares = np.empty(h), np.empty(h)
        for c in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            deviation = math.sqrt(variance[c])
            for k in range(h):
                s = _expit(location[c] + deviation * nodes[k])
                terms[k] = s * weights[k]
                squares[k] = s * s * weights[k]
            first[c], second[c] = _pairwise_sum(terms, h), _pairwise_sum(squares, h)
    return first, second
