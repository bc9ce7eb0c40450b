"""False-alarm and detection probabilities of CFAR detectors in exponential noise (method.md 3).

Noise power is exponential; a Swerling I target of mean SNR ``S`` makes the cell under test
exponential with mean ``mu (1 + S)``, so every detection probability is the false-alarm
probability with the threshold factor divided by ``1 + S``.

The threshold factor, called ``factor`` throughout this package, is the dimensionless
multiplier of a detector's statistic: a bin is a detection where its power exceeds
``factor * statistic``. It is method.md's ``alpha`` for CA and its ``T`` for OS, SO and GO,
and what the detectors' ``threshold_factor`` parameter sets instead of deriving it from
``pfa``.

Conventions: CA multiplies the *mean* of its ``n`` reference cells; OS the ``k``-th smallest
(1-based) of ``n``; SO and GO the smaller / larger of the two half-window **means**, of
``n1`` leading and ``n2`` lagging cells (method.md tabulates GO/SO factors on half-sums,
which are these divided by ``n`` for equal halves ``n1 = n2 = n``). Unequal halves arise at the
ends of a scan, where windows are truncated.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy.special import betainc, gammaln, logsumexp

#: The largest threshold factor :func:`solve_factor` searches before it gives up.
FACTOR_MAX = 1e12


class UnreachablePfa(ValueError):
    """No threshold factor below :data:`FACTOR_MAX` gives the design Pfa (SO with a half window
    of one cell, whose Pfa falls only as ``1 / factor``)."""


def ca_pfa(factor: np.ndarray, n: np.ndarray) -> np.ndarray:
    """CA-CFAR false-alarm probability ``(1 + factor / n) ** -n``.

    Parameters
    ----------
    factor : ndarray
        Threshold factor on the mean of the reference cells, dimensionless, >= 0; any shape
        broadcastable against ``n``.
    n : ndarray
        Number of reference cells, > 0.

    Returns
    -------
    ndarray, the broadcast shape of ``factor`` and ``n``
        False-alarm probability, in (0, 1].
    """
    factor, n = np.asarray(factor, dtype=float), np.asarray(n, dtype=float)
    return np.exp(-n * np.log1p(factor / n))


def ca_factor(pfa: float, n: np.ndarray) -> np.ndarray:
    """CA-CFAR threshold factor on the reference mean: ``factor = n (pfa ** (-1/n) - 1)``.

    Parameters
    ----------
    pfa : float
        Design probability of false alarm, in (0, 1).
    n : ndarray of int, any shape
        Number of reference cells, >= 0.

    Returns
    -------
    ndarray, shape of ``n``
        Threshold factor, dimensionless; inf where ``n`` is 0.
    """
    n = np.asarray(n, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(n > 0, n * np.expm1(-math.log(pfa) / np.where(n > 0, n, 1.0)), np.inf)


def os_log_pfa(factor: np.ndarray, n: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Log of the OS-CFAR false-alarm probability (Rohling 1983),
    ``sum_{i=0}^{k-1} log((n - i) / (n - i + factor))``.

    Parameters
    ----------
    factor : ndarray
        Threshold factor on the ``k``-th smallest reference cell, dimensionless, >= 0.
    n : ndarray
        Number of reference cells, > 0.
    k : ndarray of int
        1-based rank, in [1, n].

    All three broadcast against each other.

    Returns
    -------
    ndarray, the broadcast shape of the arguments
        Natural logarithm of the false-alarm probability, <= 0.
    """
    factor, n, k = np.broadcast_arrays(np.asarray(factor, float), np.asarray(n, float), np.asarray(k, int))
    if factor.ndim == 0:
        # one window (a threshold being solved): the same terms as below, as one array, and
        # their running sum in the same order
        remaining = n - np.arange(int(k))
        return np.cumsum(np.log(remaining) - np.log(remaining + factor))[-1] if k > 0 else np.float64(0.0)
    total = np.zeros(factor.shape)
    for i in range(int(k.max(initial=0))):
        use = i < k
        remaining = np.where(use, n - i, 1.0)
        total += np.where(use, np.log(remaining) - np.log(remaining + factor), 0.0)
    return total


@numba.njit(cache=True, nogil=True)
def _os_pfa_slope_rows(factor, n, k, value, slope):
    """Row by row over 2-D arrays (``n``, ``k`` may be broadcast views), rank by rank within a
    row so that the compiler can vectorise along it."""
    rate = np.empty(factor.shape[1])
    for a in range(factor.shape[0]):
        value[a, :] = 1.0
        rate[:] = 0.0
        ranks = 0
        for b in range(factor.shape[1]):
            ranks = max(ranks, k[a, b])
        for i in range(ranks):
            for b in range(factor.shape[1]):
                if i < k[a, b]:
                    remaining = n[a, b] - i
                    inverse = 1.0 / (remaining + factor[a, b])
                    value[a, b] *= remaining * inverse
                    rate[b] += inverse
        for b in range(factor.shape[1]):
            slope[a, b] = -value[a, b] * rate[b]


def os_pfa_slope(factor: np.ndarray, n: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The OS false-alarm curve ``F(factor) = prod_{i<k} (n-i)/(n-i+factor)`` and its derivative
    ``F'(factor) = -F(factor) sum_{i<k} 1/(n-i+factor)``, in one compiled pass over the bins.

    Parameters
    ----------
    factor : ndarray
        Threshold factor on the ``k``-th smallest reference cell, dimensionless, >= 0.
    n : ndarray
        Number of reference cells, > 0.
    k : ndarray of int
        1-based rank, in [1, n].

    All three broadcast against each other.

    Returns
    -------
    pfa : ndarray, the broadcast shape of the arguments
        ``F(factor)``, in (0, 1].
    slope : ndarray, the same shape
        ``dF / dfactor``, <= 0.
    """
    shape = np.broadcast_shapes(np.shape(factor), np.shape(n), np.shape(k))
    factor, n, k = (np.broadcast_to(np.asarray(x, dtype), shape) for x, dtype in
                    ((factor, np.float64), (n, np.float64), (k, np.int64)))
    rows = (1, -1) if factor.ndim < 2 else (-1, shape[-1])
    value, slope = np.empty(shape), np.empty(shape)
    _os_pfa_slope_rows(*(x.reshape(rows) for x in (factor, n, k, value, slope)))
    return value, slope


def _log_so_term(factor: np.ndarray, n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """log E[exp(-factor U) 1{U < V}] for U, V the means of n1 and n2 unit exponentials:
    ``log sum_{i<n2} C(n1-1+i, i) a^i (1 + factor/n1 + a)^-(n1+i)`` with ``a = n2 / n1``.

    Evaluated as ``-n1 log(1 + factor/n1 + a) + log P(r)`` with ``r = a / (1 + factor/n1 + a)``
    in (0, 1) and ``P`` the polynomial of the binomial coefficients, by Horner's rule, once per
    distinct window (n1, n2): a scan has few, so the per-bin cost is ``n2`` multiply-adds.
    ``-inf`` where ``n2`` is 0.
    """
    factor, n1, n2 = np.broadcast_arrays(np.asarray(factor, float), np.asarray(n1, float), np.asarray(n2, float))
    out = np.full(factor.shape, -np.inf)
    factor_flat, out_flat, n1_flat, n2_flat = factor.ravel(), out.reshape(-1), n1.ravel(), n2.ravel()
    # group the bins by window with one integer sort (np.unique over pairs sorts far slower)
    key = n1_flat.astype(np.int64) * (int(n2_flat.max(initial=0)) + 1) + n2_flat.astype(np.int64)
    order = np.argsort(key, kind="stable")
    starts = np.flatnonzero(np.r_[True, key[order][1:] != key[order][:-1]]) if key.size else np.empty(0, int)
    for members in np.split(order, starts[1:]) if key.size else []:
        m1, m2 = n1_flat[members[0]], n2_flat[members[0]]
        if m2 < 1:
            continue
        a = m2 / m1
        i = np.arange(int(m2))
        coefficients = np.exp(gammaln(m1 + i) - gammaln(i + 1) - gammaln(m1))
        base = 1.0 + factor_flat[members] / m1 + a
        r = a / base
        poly = np.full(members.size, coefficients[-1])
        for c in coefficients[-2::-1]:
            poly = poly * r + c
        out_flat[members] = np.log(poly) - m1 * np.log(base)
    return out


def so_pfa(factor: np.ndarray, n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """SO-CFAR false-alarm probability, threshold ``factor * min(mean_lead, mean_lag)``.

    For ``n1 = n2 = n`` it equals method.md's ``2 sum_{j<n} C(n-1+j, j) (2+T)^-(n+j)`` with
    method.md's factor on half-sums ``T = factor / n``. With one half empty the detector uses
    the other half alone, a CA-CFAR of that half.

    Parameters
    ----------
    factor : ndarray
        Threshold factor on the smaller half-window mean, dimensionless, >= 0.
    n1, n2 : ndarray of int
        Number of leading and of lagging reference cells, >= 0, not both 0.

    All three broadcast against each other.

    Returns
    -------
    ndarray, the broadcast shape of the arguments
        False-alarm probability, in (0, 1].
    """
    factor, n1, n2 = np.broadcast_arrays(np.asarray(factor, float), np.asarray(n1, float), np.asarray(n2, float))
    single = np.where(n1 > 0, n1, n2)
    both = (n1 > 0) & (n2 > 0)
    safe1, safe2 = np.where(both, n1, 1.0), np.where(both, n2, 1.0)
    pair = np.exp(_log_so_term(factor, safe1, safe2)) + np.exp(_log_so_term(factor, safe2, safe1))
    return np.where(both, pair, ca_pfa(factor, single))


def _log_go_term(factor: np.ndarray, n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """log E[exp(-factor U) 1{U > V}] for U, V the means of n1 and n2 unit exponentials, both > 0:
    ``-n1 log(1 + factor/n1) + log I_r(n2, n1)`` with ``r = n2 / (n1 + n2 + factor)`` and ``I``
    the regularized incomplete beta function. (Given U = u, P(V < u) is a Poisson tail; its
    expectation against exp(-factor U) is the negative-binomial tail ``sum_{j >= n2} C(n1-1+j, j)
    r^j (1 - r)^n1 = I_r(n2, n1)`` times ``(1 + factor/n1)^-n1``.) Every term is positive: no
    difference cancels, however far in the tail."""
    with np.errstate(divide="ignore"):
        return -n1 * np.log1p(factor / n1) + np.log(betainc(n2, n1, n2 / (n1 + n2 + factor)))


def go_pfa(factor: np.ndarray, n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """GO-CFAR false-alarm probability, threshold ``factor * max(mean_lead, mean_lag)``: the sum
    of :func:`_log_go_term`'s two terms, each half the larger (one half empty: a CA-CFAR of the
    other half).

    It equals ``(1 + factor/n1)^-n1 + (1 + factor/n2)^-n2 - Pfa_SO``, which is how it was
    computed before: that difference cancels in the tail, to a relative error of 4e-8 at a Pfa
    of 1e-10 and none of its digits at 1e-20 (where the factors came out far too large), where
    this is within 1e-13 of exact rational arithmetic down to 1e-137 (``tests/test_cfar.py``).

    Parameters
    ----------
    factor : ndarray
        Threshold factor on the larger half-window mean, dimensionless, >= 0.
    n1, n2 : ndarray of int
        Number of leading and of lagging reference cells, >= 0, not both 0.

    All three broadcast against each other.

    Returns
    -------
    ndarray, the broadcast shape of the arguments
        False-alarm probability, in (0, 1].
    """
    factor, n1, n2 = np.broadcast_arrays(np.asarray(factor, float), np.asarray(n1, float), np.asarray(n2, float))
    return np.exp(log_go_pfa(factor, n1, n2))


def log_go_pfa(factor: np.ndarray, n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """The natural logarithm of :func:`go_pfa` (finite where the probability underflows)."""
    factor, n1, n2 = np.broadcast_arrays(np.asarray(factor, float), np.asarray(n1, float), np.asarray(n2, float))
    both = (n1 > 0) & (n2 > 0)
    safe1, safe2 = np.where(both, n1, 1.0), np.where(both, n2, 1.0)
    pair = np.logaddexp(_log_go_term(factor, safe1, safe2), _log_go_term(factor, safe2, safe1))
    single = np.where(n1 > 0, n1, n2)
    return np.where(both, pair, -single * np.log1p(factor / np.maximum(single, 1.0)))


def solve_factor(log_pfa_of_factor, pfa: float) -> float:
    """The threshold factor ``> 0`` at which a monotone decreasing false-alarm curve equals ``pfa``.

    Solved on ``log Pfa`` with a bracketing root finder (``scipy.optimize.brentq``); the bracket
    is widened geometrically until it holds the root.

    Parameters
    ----------
    log_pfa_of_factor : callable
        ``log_pfa_of_factor(factor: float) -> float``, the natural log of the false-alarm
        probability at a threshold factor, decreasing.
    pfa : float
        Design probability of false alarm, in (0, 1).

    Returns
    -------
    float
        The threshold factor, dimensionless.

    Raises
    ------
    UnreachablePfa
        If no factor below :data:`FACTOR_MAX` reaches ``pfa``.
    """
    target = math.log(pfa)
    low, high = 1e-12, 1.0
    while log_pfa_of_factor(high) > target:
        if high >= FACTOR_MAX:
            raise UnreachablePfa(f"no threshold factor below {FACTOR_MAX:g} reaches pfa {pfa:g}")
        high = min(4.0 * high, FACTOR_MAX)
    from scipy import optimize          # imported where a threshold is solved: it takes ~0.5 s to import

    return optimize.brentq(lambda factor: log_pfa_of_factor(factor) - target, low, high, xtol=1e-14, rtol=1e-13,
                           maxiter=500)


def os_factor(pfa: float, n: int, k: int) -> float:
    """OS-CFAR threshold factor for the ``k``-th smallest of ``n`` reference cells.

    Parameters
    ----------
    pfa : float
        Design probability of false alarm, in (0, 1).
    n : int
        Number of reference cells, > 0.
    k : int
        1-based rank, in [1, n].

    Returns
    -------
    float
        The threshold factor on the ``k``-th smallest cell, dimensionless.
    """
    return solve_factor(lambda factor: float(os_log_pfa(factor, n, k)), pfa)


def so_factor(pfa: float, n1: int, n2: int) -> float:
    """SO-CFAR threshold factor on the smaller half-window mean.

    Parameters
    ----------
    pfa : float
        Design probability of false alarm, in (0, 1).
    n1, n2 : int
        Number of leading and of lagging reference cells, >= 0, not both 0.

    Returns
    -------
    float
        The threshold factor on the half-window mean (method.md's factor on half-sums is this
        divided by ``n`` for ``n1 = n2 = n``), dimensionless.
    """
    return solve_factor(lambda factor: math.log(float(so_pfa(factor, n1, n2))), pfa)


def go_factor(pfa: float, n1: int, n2: int) -> float:
    """GO-CFAR threshold factor on the larger half-window mean.

    Parameters
    ----------
    pfa : float
        Design probability of false alarm, in (0, 1).
    n1, n2 : int
        Number of leading and of lagging reference cells, >= 0, not both 0.

    Returns
    -------
    float
        The threshold factor on the half-window mean (method.md's factor on half-sums is this
        divided by ``n`` for ``n1 = n2 = n``), dimensionless.
    """
    return solve_factor(lambda factor: float(log_go_pfa(factor, n1, n2)), pfa)


def swerling1_pd(pfa_function, factor: np.ndarray, snr: np.ndarray, *args: np.ndarray) -> np.ndarray:
    """Swerling I probability of detection: the false-alarm curve at ``factor / (1 + snr)``.

    Parameters
    ----------
    pfa_function : callable
        A false-alarm curve of this module, ``pfa_function(factor, *args)``: :func:`ca_pfa`,
        :func:`so_pfa`, :func:`go_pfa`, or ``exp`` of :func:`os_log_pfa`.
    factor : ndarray
        Threshold factor, dimensionless.
    snr : ndarray
        Mean signal-to-noise ratio of the target, linear (not dB), >= 0; broadcastable against
        ``factor``.
    *args : ndarray
        The curve's window sizes (``n``; ``n, k``; ``n1, n2``).

    Returns
    -------
    ndarray, the broadcast shape of the arguments
        Probability of detection, in [0, 1].
    """
    return pfa_function(np.asarray(factor, float) / (1.0 + np.asarray(snr, float)), *args)


def kanter_required_snr(pd: float, pfa: float, n: int) -> float:
    """Mean SNR a CA-CFAR of ``n`` cells needs for ``pd`` on a Swerling I target (Kanter 1978).

    Parameters
    ----------
    pd : float
        Required probability of detection, in (pfa, 1).
    pfa : float
        Design probability of false alarm, in (0, 1).
    n : int
        Number of reference cells, > 0.

    Returns
    -------
    float
        Mean signal-to-noise ratio, linear (not dB).
    """
    return ((pd / pfa) ** (1.0 / n) - 1.0) / (1.0 - pd ** (1.0 / n))


# -- the relative variance of each detector's noise estimate, Var(mu_hat) / mu^2 ---------------


def ca_noise_relative_variance(n: np.ndarray) -> np.ndarray:
    """The mean of ``n`` exponentials: ``1 / n``.

    Parameters
    ----------
    n : ndarray of int, any shape
        Number of reference cells, > 0.

    Returns
    -------
    ndarray, shape of ``n``
        ``Var(mu_hat) / mu^2``, dimensionless.
    """
    return 1.0 / np.asarray(n, dtype=float)


def os_noise_relative_variance(n: np.ndarray, k: np.ndarray) -> np.ndarray:
    """The ``k``-th of ``n`` exponential order statistics (Renyi): the ratio of
    ``sum_{i<k} 1/(n-i)^2`` to ``(sum_{i<k} 1/(n-i))^2`` (method.md 4).

    Parameters
    ----------
    n : ndarray of int
        Number of reference cells, > 0.
    k : ndarray of int
        1-based rank, in [1, n]; broadcastable against ``n``.

    Returns
    -------
    ndarray, the broadcast shape of ``n`` and ``k``
        ``Var(x_(k)) / E[x_(k)]^2``, dimensionless.
    """
    n, k = np.broadcast_arrays(np.asarray(n, float), np.asarray(k, int))
    first, second = np.zeros(n.shape), np.zeros(n.shape)
    for i in range(int(k.max(initial=0))):
        use = i < k
        first += np.where(use, 1.0 / np.where(use, n - i, 1.0), 0.0)
        second += np.where(use, 1.0 / np.where(use, n - i, 1.0) ** 2, 0.0)
    return second / first**2


def min_of_means_moment(m: int, n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """E[min(U, V)^m] for U, V the means of n1 and n2 > 0 unit exponentials.

    Parameters
    ----------
    m : int
        Order of the moment, >= 1.
    n1, n2 : ndarray of int
        Number of leading and of lagging reference cells, > 0; broadcastable against each other.

    Returns
    -------
    ndarray, the broadcast shape of ``n1`` and ``n2``
        The moment, in units of ``mu^m`` (unit noise power).
    """
    n1, n2 = np.broadcast_arrays(np.asarray(n1, float), np.asarray(n2, float))
    def part(p: np.ndarray, q: np.ndarray) -> np.ndarray:
        # E[U^m 1{U < V}] = sum_{i<q} p^p q^i (m+p-1+i)! / ((p-1)! i! (p+q)^(m+p+i))
        terms = []
        for i in range(int(q.max(initial=0))):
            log_term = (p * np.log(p) + i * np.log(q) + gammaln(m + p + i) - gammaln(p) - gammaln(i + 1)
                        - (m + p + i) * np.log(p + q))
            terms.append(np.where(i < q, log_term, -np.inf))
        return np.exp(logsumexp(np.stack(terms), axis=0))
    return part(n1, n2) + part(n2, n1)


def so_go_noise_relative_variance(n1: np.ndarray, n2: np.ndarray, greatest: bool) -> np.ndarray:
    """Relative variance of ``min`` (SO) or ``max`` (GO) of the two half-window means.

    From the exact moments of the minimum of two independent gamma means; the maximum's follow
    from ``E[max^m] = E[U^m] + E[V^m] - E[min^m]`` with ``E[U] = 1``, ``E[U^2] = 1 + 1/n``.
    With one half empty, it is the other half's ``1 / n``.

    Parameters
    ----------
    n1, n2 : ndarray of int
        Number of leading and of lagging reference cells, >= 0; broadcastable against each other.
    greatest : bool
        True for GO (the maximum), False for SO (the minimum).

    Returns
    -------
    ndarray, the broadcast shape of ``n1`` and ``n2``
        ``Var(statistic) / E[statistic]^2``, dimensionless.
    """
    n1, n2 = np.broadcast_arrays(np.asarray(n1, float), np.asarray(n2, float))
    both = (n1 > 0) & (n2 > 0)
    safe1, safe2 = np.where(both, n1, 1.0), np.where(both, n2, 1.0)
    m1, m2 = min_of_means_moment(1, safe1, safe2), min_of_means_moment(2, safe1, safe2)
    if greatest:
        m1, m2 = 2.0 - m1, (1.0 + 1.0 / safe1) + (1.0 + 1.0 / safe2) - m2
    pair = m2 / m1**2 - 1.0
    return np.where(both, pair, 1.0 / np.where(n1 > 0, n1, np.maximum(n2, 1.0)))
