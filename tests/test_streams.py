"""The particle filter's random streams (``radarmap_plugins.filters.streams``) against the
distributions they claim, with tolerances from the samples' standard errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from radarmap_plugins.filters.streams import _ZIG_R, _ZIG_X, draw_key, draws

UNIFORM, NORMAL, BETA, LOG_GAMMA = 0, 1, 2, 3
KEY = np.uint64(0x5EED_0F_5CA4)


def test_uniforms_are_uniform_and_streams_independent():
    n = 200_000
    u = draws(UNIFORM, KEY, 0, n, 1.0, 1.0)
    assert u.min() >= 0.0 and u.max() < 1.0
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    # neighbouring streams of one key, and one stream of neighbouring keys: uncorrelated
    v = draws(UNIFORM, KEY, 1, n, 1.0, 1.0)
    w = draws(UNIFORM, KEY + np.uint64(1), 0, n, 1.0, 1.0)
    for other in (v, w):
        assert abs(np.corrcoef(u, other)[0, 1]) < 4.0 / math.sqrt(n)
    # lag-one correlation within a stream
    assert abs(np.corrcoef(u[:-1], u[1:])[0, 1]) < 4.0 / math.sqrt(n)
    # the first draws of many streams (the ones a cell update starts with) are uniform too
    first = np.array([draws(UNIFORM, KEY, c, 1, 1.0, 1.0)[0] for c in range(20_000)])
    assert stats.kstest(first, "uniform").pvalue > 1e-3


def test_streams_are_reproducible_and_keys_come_from_the_generator():
    a = draws(NORMAL, KEY, 3, 100, 1.0, 1.0)
    assert np.array_equal(a, draws(NORMAL, KEY, 3, 100, 1.0, 1.0))
    assert not np.array_equal(a, draws(NORMAL, KEY, 4, 100, 1.0, 1.0))
    keys = [draw_key(np.random.default_rng(1)) for _ in range(2)]
    assert keys[0] == keys[1] and keys[0].dtype == np.uint64
    assert draw_key(np.random.default_rng(2)) != keys[0]


def test_the_ziggurat_tables_close_at_zero():
    # equal-area layers under exp(-x^2/2) from the tail's start down must end at the mode
    top = math.sqrt(-2.0 * math.log(9.91256303526217e-3 / _ZIG_X[127] + math.exp(-0.5 * _ZIG_X[127] ** 2)))
    assert _ZIG_X[128] == 0.0 and np.all(np.diff(_ZIG_X[1:]) < 0)
    assert top < 1e-5 or math.isnan(top)     # the next layer's edge would be at (or past) 0


def test_ziggurat_normals_are_standard_normal_in_the_body_and_the_tail():
    n = 1_000_000
    z = draws(NORMAL, KEY, 7, n, 1.0, 1.0)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    assert abs(z.mean()) < 4.0 / math.sqrt(n)
    assert abs(z.var() - 1.0) < 4.0 * math.sqrt(2.0 / n)
    # the tail beyond the base strip (drawn by Marsaglia's tail method) at its exact rate
    p = 2.0 * stats.norm.sf(_ZIG_R)
    beyond = np.count_nonzero(np.abs(z) > _ZIG_R)
    assert abs(beyond - n * p) < 4.0 * math.sqrt(n * p * (1 - p))
    tail = np.abs(z[np.abs(z) > _ZIG_R])
    conditional = stats.truncnorm(_ZIG_R, np.inf).cdf
    assert stats.kstest(tail, conditional).pvalue > 1e-3


@pytest.mark.parametrize("a, b", [(2.5, 7.0), (0.3, 0.6), (1e-3, 50.0), (0.05, 2e4), (1.0, 1.0), (400.0, 3.0)])
def test_beta_draws_match_scipys_beta(a, b):
    n = 100_000
    x = draws(BETA, KEY, int(a * 1000) % 97, n, a, b)
    assert np.all((x >= 0.0) & (x <= 1.0)) and not np.isnan(x).any()
    reference = stats.beta(a, b)
    assert abs(x.mean() - reference.mean()) < 4.0 * reference.std() / math.sqrt(n)
    # the distribution function, down to the smallest doubles (a = 1e-3 puts a third of the mass
    # below 1e-300, which a double holds only as 0); the full KS test where none is that small
    for at in [1e-300, 1e-100, 1e-30, 1e-10, *reference.ppf([0.05, 0.25, 0.5, 0.75, 0.95])]:
        p = float(reference.cdf(at))
        assert abs(np.count_nonzero(x <= at) / n - p) < 4.0 * math.sqrt(p * (1 - p) / n) + 1e-12
    if reference.cdf(1e-300) < 1e-9:
        assert stats.kstest(x, reference.cdf).pvalue > 1e-3


@pytest.mark.parametrize("shape", [0.01, 0.5, 1.0, 3.7, 150.0])
def test_log_gamma_draws_match_scipys_gamma(shape):
    n = 100_000
    log_x = draws(LOG_GAMMA, KEY, 11, n, shape, 1.0)
    assert np.isfinite(log_x).all()
    # compare on the log scale: a shape of 0.01 puts most draws below 1e-30
    assert stats.kstest(log_x, lambda t: stats.gamma(shape).cdf(np.exp(t))).pvalue > 1e-3


@pytest.mark.parametrize("a, b", [(4.0, 4e6), (0.3, 2.0), (1.0, 1.0), (50.0, 0.05)])
def test_beta_draws_with_the_squeeze_are_the_draws_without_it(a, b):
    from reference.particles import beta_draws_without_squeeze

    n = 200_000
    got = draws(BETA, KEY, 7, n, a, b)
    np.testing.assert_array_equal(got.view(np.uint64), beta_draws_without_squeeze(KEY, 7, n, a, b).view(np.uint64))
