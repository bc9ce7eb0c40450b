"""References for the particle filter's kernels (``radarmap_plugins.filters.particle_kernels``)."""

from __future__ import annotations

import math

import numba
import numpy as np

from radarmap_plugins.filters import streams
from radarmap_plugins.filters import particle_kernels as pk
from radarmap_plugins.filters.particle_kernels import draw_likelihoods


def _resample_rows(weights: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Per row of ``weights`` (rows, K), the index of the candidate whose cumulative-weight
    interval holds each position of ``u`` (rows, n) in [0, 1)."""
    cumulative = np.cumsum(weights, axis=1)
    cumulative /= cumulative[:, -1:]
    # one searchsorted over rows laid end to end: row r's values are offset by r
    rows = np.arange(weights.shape[0])[:, None]
    flat = np.searchsorted((cumulative + rows).ravel(), (np.minimum(u, 1.0 - 1e-12) + rows).ravel(), side="left")
    return (flat.reshape(u.shape) - rows * weights.shape[1]).clip(0, weights.shape[1] - 1)


def stratified_reference(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Stratified resampling of every row of ``weights``: one uniform draw in each of ``n``
    equal strata of the cumulative weight.

    Parameters
    ----------
    weights : ndarray, shape (rows, K)
        Non-negative weights; each row has a positive sum.
    n : int
        Indices drawn per row.
    rng : numpy.random.Generator
        Draws ``rng.random((rows, n))``.

    Returns
    -------
    ndarray of int, shape (rows, n)
        Indices into the rows' K candidates.
    """
    u = (np.arange(n) + rng.random((weights.shape[0], n))) / n
    return _resample_rows(weights, u)


def systematic_reference(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling of every row of ``weights``: one uniform offset per row for a comb
    of ``n`` evenly spaced positions (the scheme method.md 5.2 warns against for candidates
    laid out row by row).

    Parameters
    ----------
    weights : ndarray, shape (rows, K)
        Non-negative weights; each row has a positive sum.
    n : int
        Indices drawn per row.
    rng : numpy.random.Generator
        Draws ``rng.random((rows, 1))``.

    Returns
    -------
    ndarray of int, shape (rows, n)
        Indices into the rows' K candidates.
    """
    u = (np.arange(n) + rng.random((weights.shape[0], 1))) / n
    return _resample_rows(weights, u)


def full_update_reference(particles, detected, theta_d, theta_d_std, theta_fa, theta_fa_std, n_samples, rng):
    """:func:`~radarmap_plugins.filters.particle_kernels.full_update` for equal-weight particles,
    vectorised over cells, with the likelihoods drawn by scipy.

    Parameters
    ----------
    particles : ndarray, shape (cells, N)
        Occupancy probabilities (not the kernels' stored form).
    detected, theta_d, theta_d_std, theta_fa, theta_fa_std : ndarray, shape (cells,)
    n_samples : int
        M, the likelihood samples per cell.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (cells, N)
        The resampled occupancy probabilities, equal weights.
    """
    td, tf = draw_likelihoods(theta_d, theta_d_std, theta_fa, theta_fa_std, n_samples, rng)
    hit = np.asarray(detected, bool)[:, None]
    l1 = np.where(hit, td, 1.0 - td)[:, None, :]
    l0 = np.where(hit, tf, 1.0 - tf)[:, None, :]
    p = particles.astype(float)[:, :, None]
    gamma = l1 * p + l0 * (1.0 - p)
    candidates = (l1 * p / gamma).reshape(p.shape[0], -1)
    chosen = stratified_reference(gamma.reshape(p.shape[0], -1), particles.shape[1], rng)
    return np.take_along_axis(candidates, chosen, axis=1)


@numba.njit(cache=True)
def beta_draws_without_squeeze(key, index, n, a, b):
    """``n`` Beta(a, b) draws of stream ``index`` of ``key`` by Marsaglia and Tsang's Gamma
    draws with the logarithmic test only (:func:`radarmap_plugins.filters.streams.beta` before
    it took the squeeze): the same stream, so the same draws where the squeeze is right."""
    state = streams.seed(key, index)
    out = np.empty(n)
    for i in range(n):
        logs = np.empty(2)
        for j, shape in enumerate((a, b)):
            boost = 0.0
            if shape < 1.0:
                u, state = streams.uniform(state)
                boost = math.log(1.0 - u) / shape
                shape += 1.0
            d = shape - 1.0 / 3.0
            c = 1.0 / math.sqrt(9.0 * d)
            while True:
                x, state = streams.normal(state)
                v = 1.0 + c * x
                if v <= 0.0:
                    continue
                v = v * v * v
                u, state = streams.uniform(state)
                if math.log(1.0 - u) < 0.5 * x * x + d - d * v + d * math.log(v):
                    logs[j] = math.log(d) + math.log(v) + boost
                    break
        out[i] = 0.0 if logs[1] - logs[0] > 745.0 else 1.0 / (1.0 + math.exp(logs[1] - logs[0]))
    return out


@numba.njit(cache=True)
def bayes_with_branches(x, l1, l0, tiny):
    """The kernels' Bayes step of one stored particle as it was written before it became
    selects: the stored posterior (its min(p, 1 - p) at least ``tiny``, the storage type's
    smallest normal number) and gamma (the particle and 0 where gamma is 0)."""
    if math.copysign(1.0, x) < 0.0:
        p, q = 1.0 + x, -x
    else:
        p, q = x, 1.0 - x
    a, b = l1 * p, l0 * q
    gamma = a + b
    if gamma <= 0.0:
        return x, 0.0
    p, q = a / gamma, b / gamma
    return (max(p, tiny) if p <= q else -max(q, tiny)), gamma


@numba.njit(cache=True)
def full_update_one_pair_at_a_time(particles, weights, rows, detected, theta_d, theta_d_std, theta_fa,
                                   theta_fa_std, n_samples, key):
    """:func:`~radarmap_plugins.filters.particle_kernels.full_update` as it was before it took
    a cell's pairs through the Bayes step first and summed after: one pair after another, the
    running sum beside each (the same streams, so the same result bit for bit). In place."""
    n = particles.shape[1]
    tiny = pk.FLOOR_FLOAT32 if particles.itemsize == 4 else pk.FLOOR_FLOAT64
    candidates, cumulative = np.empty(n * n_samples), np.empty(n * n_samples)
    l1s, l0s = np.empty(n_samples), np.empty(n_samples)
    chosen = np.empty(n, dtype=np.int64)
    for c in range(rows.size):
        r, hit, state = rows[c], detected[c], streams.seed(key, c)
        low, span = pk._truncation(theta_d[c], theta_d_std[c])
        shapes = pk._beta_shapes(theta_fa[c], theta_fa_std[c])
        for j in range(n_samples):
            td, state = pk._truncated_normal(theta_d[c], theta_d_std[c], low, span, state)
            tf, state = pk._beta(theta_fa[c], theta_fa_std[c], shapes, state)
            l1s[j] = td if hit else 1.0 - td
            l0s[j] = tf if hit else 1.0 - tf
        running = 0.0
        for i in range(n):
            for j in range(n_samples):
                k = i * n_samples + j
                candidates[k], gamma = bayes_with_branches(particles[r, i], l1s[j], l0s[j], tiny)
                running += weights[r, i] * gamma / n_samples
                cumulative[k] = running
        if running <= 0.0:
            continue
        pk._stratified(cumulative, n, state, chosen)
        for i in range(n):
            particles[r, i] = candidates[chosen[i]]
            weights[r, i] = 1.0 / n


@numba.njit(cache=True)
def paired_update_one_draw_at_a_time(particles, weights, rows, detected, theta_d, theta_d_std, theta_fa,
                                     theta_fa_std, resample_below, key):
    """:func:`~radarmap_plugins.filters.particle_kernels.paired_update` as it was before it drew
    a cell's likelihoods together and took the Bayes step on all its particles at once: one
    cell after another, each particle drawing its theta_d and theta_fa and passing through the
    Bayes step in turn (the same streams, so the same result bit for bit). In place."""
    n = particles.shape[1]
    tiny = pk.FLOOR_FLOAT32 if particles.itemsize == 4 else pk.FLOOR_FLOAT64
    p_new, w_new, cumulative = np.empty(n), np.empty(n), np.empty(n)
    chosen = np.empty(n, dtype=np.int64)
    for c in range(rows.size):
        r, hit, state = rows[c], detected[c], streams.seed(key, c)
        low, span = pk._truncation(theta_d[c], theta_d_std[c])
        shapes = pk._beta_shapes(theta_fa[c], theta_fa_std[c])
        total = square = 0.0
        for i in range(n):
            td, state = pk._truncated_normal(theta_d[c], theta_d_std[c], low, span, state)
            tf, state = pk._beta(theta_fa[c], theta_fa_std[c], shapes, state)
            p_new[i], gamma = bayes_with_branches(particles[r, i], td if hit else 1.0 - td, tf if hit else 1.0 - tf, tiny)
            w_new[i] = weights[r, i] * gamma
            total += w_new[i]
            square += w_new[i] * w_new[i]
        if total <= 0.0 or square <= 0.0:
            continue
        if total * total / square < resample_below * n:
            running = 0.0
            for i in range(n):
                running += w_new[i]
                cumulative[i] = running
            pk._stratified(cumulative, n, state, chosen)
            for i in range(n):
                particles[r, i] = p_new[chosen[i]]
                weights[r, i] = 1.0 / n
        else:
            for i in range(n):
                particles[r, i] = p_new[i]
                weights[r, i] = w_new[i] * (1.0 / total)
