"""The particle filter's cell updates (method.md 5.2): numba kernels, and the storage encoding
of particles and a scipy sampler of the likelihoods in numpy.

Each observed cell holds ``N`` particles ``p_i`` (an occupancy probability given that particle's
history of likelihood draws) with weights ``w_i``. An update draws measurement likelihoods
``theta = (theta_d, theta_fa)``, passes every particle through the discrete Bayes step with
them, and weights it by the probability it gave the decision:

    L1 = theta_d if D else 1 - theta_d,   L0 = theta_fa if D else 1 - theta_fa
    gamma = L1 p + L0 (1 - p),   p' = L1 p / gamma,   w' ~ w gamma

Each particle is stored as the smaller of ``p`` and ``1 - p``, negative (by its sign bit) when
it is ``1 - p``: both ends then keep their full relative precision. Stored as ``p`` itself, a
cell that some detections made certain would round to ``p = 1`` exactly, and no number of
misses could bring it back.

``theta_d`` is Gaussian truncated to [0, 1] (drawn by rejection of normal draws where [0, 1]
holds at least a quarter of the Gaussian's mass, else by its inverse distribution function);
``theta_fa`` is Beta of the given mean and standard deviation (exact when that is 0). Resampling
is stratified: one uniform draw per stratum, so that candidates laid out row by row cannot
collapse onto one likelihood sample (method.md 5.2's trap of systematic resampling). Cells are
updated in parallel, each drawing from its own stream of the update's key (:mod:`.streams`).
The tests compare the kernels with plain numpy versions in ``tests/reference/particles.py``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .streams import beta_prepared, gamma_constants, normal, seed, uniform

# Acklam's rational approximation of the standard normal quantile (relative error 1.15e-9).
_A = (-3.969683028665376e01, 2.209460984245205e02, -2.759285104469687e02, 1.383577518672690e02,
      -3.066479806614716e01, 2.506628277459239e00)
_B = (-5.447609879822406e01, 1.615858368580409e02, -1.556989798598866e02, 6.680131188771972e01,
      -1.328068155288572e01)
_C = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e00, -2.549732539343734e00,
      4.374664141464968e00, 2.938163982698783e00)
_D = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00, 3.754408661907416e00)
_LOW = 0.02425


@numba.njit(cache=True, nogil=True, inline="always")
def _normal_quantile(q):
    if q < _LOW:
        t = math.sqrt(-2.0 * math.log(q))
        return (((((_C[0] * t + _C[1]) * t + _C[2]) * t + _C[3]) * t + _C[4]) * t + _C[5]) / \
            ((((_D[0] * t + _D[1]) * t + _D[2]) * t + _D[3]) * t + 1.0)
    if q > 1.0 - _LOW:
        t = math.sqrt(-2.0 * math.log(1.0 - q))
        return -(((((_C[0] * t + _C[1]) * t + _C[2]) * t + _C[3]) * t + _C[4]) * t + _C[5]) / \
            ((((_D[0] * t + _D[1]) * t + _D[2]) * t + _D[3]) * t + 1.0)
    u = q - 0.5
    r = u * u
    return (((((_A[0] * r + _A[1]) * r + _A[2]) * r + _A[3]) * r + _A[4]) * r + _A[5]) * u / \
        (((((_B[0] * r + _B[1]) * r + _B[2]) * r + _B[3]) * r + _B[4]) * r + 1.0)


@numba.njit(cache=True, nogil=True, inline="always")
def _normal_cdf(x):
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


_REJECT_ABOVE = 0.25  # mass of [0, 1] from which rejection of normal draws beats inversion
#: A theta_fa std beyond a Beta's largest, sqrt(m (1 - m)), is drawn at this share of it.
BETA_WIDEST = 0.999


@numba.njit(cache=True, nogil=True, inline="always")
def _truncated_normal(mean, std, low_cdf, cdf_span, state):
    """A draw from N(mean, std) truncated to [0, 1]: by rejection of ziggurat normals where the
    mass ``cdf_span`` of [0, 1] is at least 1/4, else by the inverse distribution function
    from ``low_cdf``, the standard normal CDF at (0 - mean)/std. Both computed once per cell.
    Returns the draw and the stream's advanced state."""
    if std <= 0.0 or cdf_span <= 0.0:
        return min(max(mean, 0.0), 1.0), state
    if cdf_span >= _REJECT_ABOVE:
        while True:
            z, state = normal(state)
            x = mean + std * z
            if 0.0 <= x <= 1.0:
                return x, state
    u, state = uniform(state)
    q = min(max(low_cdf + u * cdf_span, 1e-300), 1.0 - 1e-16)
    return min(max(mean + std * _normal_quantile(q), 0.0), 1.0), state


@numba.njit(cache=True, nogil=True, inline="always")
def _rejected_normals(mean, std, state, out):
    """Fill ``out`` with draws of N(mean, std) truncated to [0, 1] by rejection, std > 0: the
    draws, and the advanced state, of ``out.size`` calls of :func:`_truncated_normal` where it
    rejects. Every draw is written and the count of kept ones advanced by the test's outcome,
    so that no branch waits on a rejection (about one draw in six on real scans, each a
    mispredicted branch there)."""
    kept = 0
    while kept < out.size:
        z, state = normal(state)
        x = mean + std * z
        out[kept] = x
        kept += (0.0 <= x) & (x <= 1.0)
    return state


@numba.njit(cache=True, nogil=True, inline="always")
def _truncation(mean, std):
    if std <= 0.0:
        return 0.0, 0.0
    low = _normal_cdf((0.0 - mean) / std)
    return low, _normal_cdf((1.0 - mean) / std) - low


@numba.njit(cache=True, nogil=True, inline="always")
def _beta_shapes(mean, std):
    """What the Beta draws of a mean and a standard deviation need of them: each shape's
    :func:`.streams.gamma_constants`, the shapes floored at 1e-9 as in :func:`draw_likelihoods`
    (NaN constants where the std is 0, which draws nothing)."""
    if std * std <= 0.0:
        return gamma_constants(math.nan), gamma_constants(math.nan)
    # a std near or beyond what a Beta of this mean allows, sqrt(m (1 - m)): the widest Beta of
    # the mean (BETA_WIDEST of it), where both shapes floored made every mean 0.5
    common = max(mean * (1.0 - mean) / (std * std) - 1.0, 1.0 / (BETA_WIDEST * BETA_WIDEST) - 1.0)
    return gamma_constants(max(mean * common, 1e-9)), gamma_constants(max((1.0 - mean) * common, 1e-9))


@numba.njit(cache=True, nogil=True, inline="always")
def _beta(mean, std, shapes, state):
    """A Beta draw of the given mean and std (``shapes`` from :func:`_beta_shapes`); the mean
    itself where the std is 0 or the shapes are not usable (a NaN mean, a std whose square
    underflows, a mean of 0 or 1: no Beta has it with a spread)."""
    if std * std <= 0.0 or mean * (1.0 - mean) <= 0.0:
        return mean, state
    draw, state = beta_prepared(shapes[0], shapes[1], state)
    return (mean if math.isnan(draw) else draw), state


#: The least a stored particle's min(p, 1 - p) may be, per storage type: the smallest normal
#: number. Below it 1 - p underflows to 0 after about 55 strong detections, p = 1 exactly, and
#: no number of misses could bring the cell back (the module docstring's promise).
FLOOR_FLOAT64 = float(np.finfo(np.float64).tiny)
FLOOR_FLOAT32 = float(np.finfo(np.float32).tiny)


@numba.njit(cache=True, nogil=True, inline="always")
def _floor_of(particles):
    """The floor of :data:`FLOOR_FLOAT64` or :data:`FLOOR_FLOAT32` for the particles' storage."""
    return FLOOR_FLOAT32 if particles.itemsize == 4 else FLOOR_FLOAT64


@numba.njit(cache=True, nogil=True, inline="always")
def _bayes(x, l1, l0, floor):
    """One particle through the Bayes step: the stored posterior (its min(p, 1 - p) at least
    ``floor``) and ``gamma`` (the particle itself and 0 where gamma is 0). Written as selects,
    without a branch, so that a loop of them runs on vector instructions (their divisions too,
    under numpy's error model: a quotient by a gamma of 0 is computed and not used)."""
    flipped = math.copysign(1.0, x) < 0.0
    p = 1.0 + x if flipped else x
    q = -x if flipped else 1.0 - x
    a, b = l1 * p, l0 * q
    gamma = a + b
    a, b = a / gamma, b / gamma
    empty = gamma <= 0.0
    smaller = max(min(a, b), floor)
    return (x if empty else (smaller if a <= b else -smaller)), (0.0 if empty else gamma)


@numba.njit(cache=True, nogil=True)
def _stratified(cumulative, n, state, out):
    """Fill ``out`` with ``n`` indices into the increasing ``cumulative`` weights (total last),
    one uniform of the stream ``state`` per stratum; returns the advanced state."""
    total = cumulative[cumulative.size - 1]
    j = 0
    for k in range(n):
        v, state = uniform(state)
        u = (k + v) / n * total
        while j < cumulative.size - 1 and cumulative[j] < u:
            j += 1
        out[k] = j
    return state


_CHUNK = 256  # cells per parallel task, each task with its own scratch arrays


@numba.njit(cache=True, nogil=True, inline="always")
def _bayes_rows(x, w, td, tf, hit, p_new, w_new, floor):
    """:func:`_bayes` of every particle ``x[i]`` with its draws ``td[i]`` and ``tf[i]``, and its
    new weight ``w[i] gamma``: a loop without a branch or a draw, on vector instructions."""
    for i in range(x.size):
        p_new[i], gamma = _bayes(x[i], td[i] if hit else 1.0 - td[i], tf[i] if hit else 1.0 - tf[i], floor)
        w_new[i] = w[i] * gamma


@numba.njit(cache=True, error_model="numpy", nogil=True)
def _paired_cell(particles, weights, r, hit, td_mean, td_std, tf_mean, tf_std, resample_below, state,
                 p_new, w_new, cumulative, chosen, td_draws, tf_draws):
    """One cell's paired update (see :func:`paired_update`), in place, from stream ``state``."""
    n_particles = particles.shape[1]
    low, span = _truncation(td_mean, td_std)
    if tf_std * tf_std <= 0.0 and td_std > 0.0 and span >= _REJECT_ABOVE:
        # with a fixed theta_fa the stream holds theta_d's draws alone
        state = _rejected_normals(td_mean, td_std, state, td_draws)
        tf_draws[:] = tf_mean
    else:
        shapes = _beta_shapes(tf_mean, tf_std)
        for i in range(n_particles):
            td_draws[i], state = _truncated_normal(td_mean, td_std, low, span, state)
            tf_draws[i], state = _beta(tf_mean, tf_std, shapes, state)
    _bayes_rows(particles[r], weights[r], td_draws, tf_draws, hit, p_new, w_new, _floor_of(particles))
    total = 0.0
    square = 0.0
    for i in range(n_particles):
        total += w_new[i]
        square += w_new[i] * w_new[i]
    if total <= 0.0 or square <= 0.0:
        return
    scale = 1.0 / total
    if total * total / square < resample_below * n_particles:     # the effective sample size
        running = 0.0
        for i in range(n_particles):
            running += w_new[i]
            cumulative[i] = running
        _stratified(cumulative, n_particles, state, chosen)
        for i in range(n_particles):
            particles[r, i] = p_new[chosen[i]]
            weights[r, i] = 1.0 / n_particles
    else:
        for i in range(n_particles):
            particles[r, i] = p_new[i]
            weights[r, i] = w_new[i] * scale


@numba.njit(cache=True, nogil=True, parallel=True)
def paired_update(particles, weights, rows, detected, theta_d, theta_d_std, theta_fa, theta_fa_std,
                  resample_below, key):
    """Each particle draws its own likelihoods (M = 1); a cell is resampled when its effective
    sample size falls below ``resample_below * N``. Updates ``particles`` and ``weights`` in
    place, cells in parallel, cell ``c`` from stream ``c`` of ``key`` (:mod:`.streams`): the
    same result for any thread count.

    Parameters
    ----------
    particles : ndarray of float64, shape (n_rows, N)
        Stored particles (see the module docstring), one row per cell.
    weights : ndarray of float32, shape (n_rows, N)
        Their weights; each row sums to 1.
    rows : ndarray of int, shape (n,)
        The row of every observed cell, distinct.
    detected : ndarray of bool, shape (n,)
        The cells' decisions.
    theta_d, theta_d_std : ndarray of float64, shape (n,)
        Mean and standard deviation of the Gaussian of theta_d (truncated to [0, 1]).
    theta_fa, theta_fa_std : ndarray of float64, shape (n,)
        Mean and standard deviation of the Beta of theta_fa (a fixed value where the std is 0).
    resample_below : float
        Fraction of ``N``, in [0, 1].
    key : uint64
        The update's key (:func:`.streams.draw_key`), the only source of randomness.

    Returns
    -------
    None
    """
    n_particles = particles.shape[1]
    for chunk in numba.prange((rows.size + _CHUNK - 1) // _CHUNK):
        p_new = np.empty(n_particles)
        w_new = np.empty(n_particles)
        cumulative = np.empty(n_particles)
        chosen = np.empty(n_particles, dtype=np.int64)
        td_draws = np.empty(n_particles)
        tf_draws = np.empty(n_particles)
        for c in range(chunk * _CHUNK, min(rows.size, (chunk + 1) * _CHUNK)):
            _paired_cell(particles, weights, rows[c], detected[c], theta_d[c], theta_d_std[c], theta_fa[c],
                         theta_fa_std[c], resample_below, seed(key, c), p_new, w_new, cumulative, chosen,
                         td_draws, tf_draws)


@numba.njit(cache=True, error_model="numpy", nogil=True)
def _full_cell(particles, weights, r, hit, td_mean, td_std, tf_mean, tf_std, state,
               candidates, cumulative, l1s, l0s, chosen):
    """One cell's full-mixing update (see :func:`full_update`), in place, from stream ``state``."""
    n_particles, n_samples = particles.shape[1], l1s.size
    low, span = _truncation(td_mean, td_std)
    shapes = _beta_shapes(tf_mean, tf_std)
    for j in range(n_samples):
        td, state = _truncated_normal(td_mean, td_std, low, span, state)
        tf, state = _beta(tf_mean, tf_std, shapes, state)
        l1s[j] = td if hit else 1.0 - td
        l0s[j] = tf if hit else 1.0 - tf
    # every pair through the Bayes step first (vector instructions), its gamma held in
    # ``cumulative``, then the running sum in the pairs' order
    floor = _floor_of(particles)
    for i in range(n_particles):
        x = particles[r, i]
        for j in range(n_samples):
            candidates[i * n_samples + j], cumulative[i * n_samples + j] = _bayes(x, l1s[j], l0s[j], floor)
    running = 0.0
    for i in range(n_particles):
        w = weights[r, i]
        for j in range(n_samples):
            k = i * n_samples + j
            running += w * cumulative[k] / n_samples
            cumulative[k] = running
    if running <= 0.0:
        return
    _stratified(cumulative, n_particles, state, chosen)
    for i in range(n_particles):
        particles[r, i] = candidates[chosen[i]]
        weights[r, i] = 1.0 / n_particles


@numba.njit(cache=True, nogil=True, parallel=True)
def full_update(particles, weights, rows, detected, theta_d, theta_d_std, theta_fa, theta_fa_std,
                n_samples, key):
    """The paper's mixing: M likelihood samples, all N x M pairs through the Bayes step with
    weights ``w_i gamma_ij / M``, stratified resampling back to N equal weights. Updates
    ``particles`` and ``weights`` in place, cells in parallel as :func:`paired_update` does.

    Parameters
    ----------
    particles, weights, rows, detected, theta_d, theta_d_std, theta_fa, theta_fa_std
        As :func:`paired_update` takes them.
    n_samples : int
        M, the likelihood samples per cell, >= 1.
    key : uint64
        The update's key (:func:`.streams.draw_key`), the only source of randomness.

    Returns
    -------
    None
    """
    n_particles = particles.shape[1]
    for chunk in numba.prange((rows.size + _CHUNK - 1) // _CHUNK):
        candidates = np.empty(n_particles * n_samples)
        cumulative = np.empty(n_particles * n_samples)
        l1s = np.empty(n_samples)
        l0s = np.empty(n_samples)
        chosen = np.empty(n_particles, dtype=np.int64)
        for c in range(chunk * _CHUNK, min(rows.size, (chunk + 1) * _CHUNK)):
            _full_cell(particles, weights, rows[c], detected[c], theta_d[c], theta_d_std[c], theta_fa[c],
                       theta_fa_std[c], seed(key, c), candidates, cumulative, l1s, l0s, chosen)


# -- in numpy: the storage encoding of whole arrays, and likelihood samples by scipy -----------


def decode(stored: np.ndarray) -> np.ndarray:
    """Occupancy probabilities of stored particles (see the module docstring).

    Parameters
    ----------
    stored : ndarray, any shape
        Stored particles: ``p`` where ``p <= 0.5``, else ``-(1 - p)``.

    Returns
    -------
    ndarray, shape of ``stored``
        Occupancy probabilities ``p``, in [0, 1], float64 (``1 + stored`` in float32 would round
        a near-certain float32 particle to 1).
    """
    stored = np.asarray(stored, dtype=np.float64)
    return np.where(np.signbit(stored), 1.0 + stored, stored)


def encode(p: np.ndarray) -> np.ndarray:
    """Stored particles of occupancy probabilities ``p``.

    Parameters
    ----------
    p : ndarray, any shape
        Occupancy probabilities, in [0, 1].

    Returns
    -------
    ndarray of float64, shape of ``p``
        Stored particles: ``p`` where ``p <= 0.5``, else ``-(1 - p)``.
    """
    p = np.asarray(p, dtype=np.float64)
    return np.where(p <= 0.5, p, -(1.0 - p))


def draw_likelihoods(theta_d, theta_d_std, theta_fa, theta_fa_std, size, rng):
    """Likelihood samples by scipy: ``theta_d`` truncated normal, ``theta_fa`` Beta.

    The distributions the kernels draw from, for figures (``examples/experiment1.py``) and for
    the numpy reference of the tests.

    Parameters
    ----------
    theta_d, theta_d_std : array_like, shape (n,)
        Mean and standard deviation of the Gaussian of theta_d, truncated to [0, 1].
    theta_fa, theta_fa_std : array_like, shape (n,)
        Mean and standard deviation of the Beta of theta_fa (the mean itself where the std is 0).
    size : int
        Samples per bin or cell.
    rng : numpy.random.Generator

    Returns
    -------
    theta_d, theta_fa : ndarray, shape (n, size)
        The samples, probabilities in [0, 1].
    """
    from scipy import stats
    theta_d, theta_d_std = np.asarray(theta_d, float)[:, None], np.asarray(theta_d_std, float)[:, None]
    theta_fa, theta_fa_std = np.asarray(theta_fa, float)[:, None], np.asarray(theta_fa_std, float)[:, None]
    shape = (theta_d.shape[0], size)
    safe = np.where(theta_d_std > 0, theta_d_std, 1.0)
    td = stats.truncnorm.rvs((0.0 - theta_d) / safe, (1.0 - theta_d) / safe, loc=theta_d, scale=safe, size=shape,
                             random_state=rng)
    td = np.where(theta_d_std > 0, td, np.clip(theta_d, 0.0, 1.0))
    spread = np.where(theta_fa_std > 0, theta_fa_std, 1.0)
    common = np.maximum(theta_fa * (1.0 - theta_fa) / spread**2 - 1.0, 1.0 / BETA_WIDEST**2 - 1.0)
    a, b = np.maximum(theta_fa * common, 1e-9), np.maximum((1.0 - theta_fa) * common, 1e-9)
    tf = np.where((theta_fa_std > 0) & (theta_fa * (1.0 - theta_fa) > 0), stats.beta.rvs(a, b, size=shape,
                                                                                         random_state=rng), theta_fa)
    return td, tf



@numba.njit(cache=True, nogil=True, parallel=True)
def weighted_means(particles, weights, rows, out):
    """``out[i]``: the weighted mean occupancy of row ``rows[i]``'s particles (0.5 where the row
    is -1, a cell never observed), sums in the particles' order.

    Parameters
    ----------
    particles : ndarray of float64 or float32, shape (n_rows, n)
        Stored particles (:func:`decode`).
    weights : ndarray of float32, shape (n_rows, n)
    rows : ndarray of int, shape (m,)
    out : ndarray of float64, shape (m,)
    """
    n = particles.shape[1]
    for i in numba.prange(rows.size):
        r = rows[i]
        if r < 0:
            out[i] = 0.5
            continue
        total, weighted = 0.0, 0.0
        for j in range(n):
            w, v = np.float64(weights[r, j]), np.float64(particles[r, j])
            total += w
            weighted += w * (1.0 + v if math.copysign(1.0, v) < 0.0 else v)
        out[i] = weighted / total
