"""Occupancy filters against exact posteriors, brute force and each other (method.md 5).

Monte Carlo tolerances are four standard errors, estimated from the spread over independent
cells that all see the same history of decisions.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from filterpy.monte_carlo import resampling as filterpy_resampling
from scipy import special, stats
from scipy.special import expit

import radarmap
from radarmap import BuildContext, CellMeasurements, GridSpec
from radarmap_plugins.filters.evidential import dempster, sensor_masses
from radarmap_plugins.filters.moment import truncated_mean, truncated_variance
from radarmap_plugins.filters.moment_kernels import digamma, trigamma
from radarmap_plugins.filters.particle_kernels import _stratified, encode
from radarmap_plugins.filters.streams import draws, uniform
from radarmap_plugins.filters.streams import seed as stream_seed

from reference.moment import moment_update_reference
from reference.particles import (
    full_update_one_pair_at_a_time,
    full_update_reference,
    paired_update_one_draw_at_a_time,
    stratified_reference,
    systematic_reference,
)

N_CELLS = 2000


def make(kind: str, n_cells: int = N_CELLS, seed: int = 7, **params):
    grid = GridSpec(resolution_m=1.0, size_m=(float(n_cells), 1.0))
    return radarmap.create("filter", {"type": kind, **params}, context=BuildContext(grid, np.random.default_rng(seed)))


def history(seed: int, steps: int = 6, uncertain: bool = True):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        out.append((bool(rng.random() < 0.5), rng.uniform(0.3, 0.8), rng.uniform(0.05, 0.2) if uncertain else 0.0,
                    rng.uniform(0.01, 0.1), rng.uniform(0.0, 0.02) if uncertain else 0.0))
    return out


def measurements(step, n_cells: int = N_CELLS) -> CellMeasurements:
    z, td, tds, tf, tfs = step
    full = lambda v: np.full(n_cells, v)  # noqa: E731
    return CellMeasurements(np.arange(n_cells), np.full(n_cells, z), full(td), full(tds), full(tf), full(tfs),
                            np.ones(n_cells, int))


def exact_posterior(steps) -> float:
    """Bayes with the mean likelihoods (the likelihoods are independent between updates)."""
    log_odds = 0.0
    for z, td, tds, tf, _ in steps:
        mean_d = float(truncated_mean(td, tds))
        log_odds += math.log(mean_d if z else 1 - mean_d) - math.log(tf if z else 1 - tf)
    return float(expit(log_odds))


def run(filt, steps):
    for step in steps:
        filt.update(measurements(step, filt.store.n_cells))
    result = filt.map()
    return result.mean.ravel(), result.variance.ravel()


def test_truncated_gaussian_moments_match_scipy():
    mean, std = np.array([0.0, 0.3, 0.95, 1e-6, 0.5]), np.array([0.3, 0.1, 0.2, 1e-5, 0.0])
    safe = np.where(std > 0, std, 1.0)
    a, b = -mean / safe, (1 - mean) / safe
    reference = stats.truncnorm(a, b, loc=mean, scale=safe)
    np.testing.assert_allclose(truncated_mean(mean, std)[:4], reference.mean()[:4], rtol=1e-9)
    np.testing.assert_allclose(truncated_variance(mean, std)[:4], reference.var()[:4], rtol=1e-7)
    assert truncated_mean(mean, std)[4] == 0.5 and truncated_variance(mean, std)[4] == 0.0


@pytest.mark.parametrize("mixing", ["paired", "full"])
def test_particle_filter_without_likelihood_uncertainty_is_the_binary_bayes_filter(mixing):
    steps = history(11, uncertain=False)
    mean, variance = run(make("particle", n_cells=50, n_particles=64, mixing=mixing), steps)
    bayes_mean, _ = run(make("binary_bayes", n_cells=50, clamp_min=None, clamp_max=None), steps)
    np.testing.assert_allclose(mean, bayes_mean, rtol=1e-12)
    # float32 particles, stored as min(p, 1 - p): each step rounds that by at most 2^-24 of
    # itself, and Bayes steps scale the odds, so n steps leave at most (n + 1) 2^-24 of it
    single, _ = run(make("particle", n_cells=50, n_particles=64, mixing=mixing, storage="float32"), steps)
    bound = (len(steps) + 1) * 2.0**-24 * np.minimum(bayes_mean, 1.0 - bayes_mean)
    assert np.all(np.abs(single - bayes_mean) <= bound)
    np.testing.assert_allclose(variance, 0.0, atol=1e-10)


@pytest.mark.parametrize("seed", [1, 2])
def test_particle_mean_converges_to_the_exact_posterior(seed):
    steps = history(seed)
    exact = exact_posterior(steps)
    errors = []
    for n_particles in (25, 1000):
        mean, _ = run(make("particle", n_particles=n_particles), steps)
        errors.append(abs(mean.mean() - exact))
        standard_error = mean.std() / math.sqrt(mean.size)
    assert errors[1] < 4 * standard_error          # no bias left at N = 1000
    assert errors[1] < errors[0]                   # and less than at N = 25


@pytest.mark.slow
def test_paired_and_full_mixing_agree_in_distribution():
    steps = history(3)
    paired_mean, paired_var = run(make("particle", n_particles=200), steps)
    full_mean, full_var = run(make("particle", n_particles=200, mixing="full", n_likelihood_samples=200), steps)
    for a, b in [(paired_mean, full_mean), (paired_var, full_var)]:
        se = math.sqrt(a.var() / a.size + b.var() / b.size)
        assert abs(a.mean() - b.mean()) < 4 * se + 1e-3 * abs(a.mean())
    # the particles themselves: one cell's cloud from each, pooled over cells, same distribution
    p_filter = make("particle", n_cells=200, n_particles=100)
    f_filter = make("particle", n_cells=200, n_particles=100, mixing="full", n_likelihood_samples=200)
    for filt in (p_filter, f_filter):
        run(filt, steps)
    paired_cloud = _resampled(p_filter)
    full_cloud = f_filter.particles_of(np.arange(200))[0].ravel()
    assert stats.ks_2samp(paired_cloud, full_cloud).pvalue > 1e-3


def _resampled(filt):
    particles, weights = filt.particles_of(np.arange(filt.store.n_cells))
    chosen = stratified_reference(weights.astype(float), particles.shape[1], np.random.default_rng(0))
    return np.take_along_axis(particles, chosen, axis=1).ravel()


def test_full_mixing_kernel_agrees_with_the_numpy_reference():
    steps = history(4)
    filt = make("particle", n_particles=100, mixing="full", n_likelihood_samples=20)
    rng = np.random.default_rng(8)
    reference = np.full((N_CELLS, 100), 0.5)
    for step in steps:
        m = measurements(step)
        filt.update(m)
        reference = full_update_reference(reference, m.detected, m.theta_d, m.theta_d_std, m.theta_fa,
                                          m.theta_fa_std, 20, rng)
    kernel_mean = filt.map().mean.ravel()
    reference_mean = reference.mean(axis=1)
    se = math.sqrt(kernel_mean.var() / N_CELLS + reference_mean.var() / N_CELLS)
    assert abs(kernel_mean.mean() - reference_mean.mean()) < 4 * se



@pytest.mark.parametrize("mixing", ["paired", "full"])
def test_a_cell_made_certain_by_detections_is_brought_back_by_misses(mixing):
    """Five strong detections (theta_fa 1e-6) put P(occupied) within 1e-20 of 1, below the
    resolution of a float64 near 1; forty misses of a likely target then make it empty. The
    exact posterior (mean likelihoods) goes from 1 - 1e-25 to 1e-26; each cell's particle mean
    must follow it to within a decade (particles stored as p would stay at 1)."""
    hit, miss = (True, 0.6, 0.15, 1e-6, 0.0), (False, 0.967, 0.033, 1e-6, 0.0)
    filt = make("particle", n_cells=200, n_particles=200, mixing=mixing)
    mean, _ = run(filt, [hit] * 5 + [miss] * 40)
    exact = exact_posterior([hit] * 5 + [miss] * 40)
    assert 1e-30 < exact < 1e-20
    assert np.abs(np.median(np.log10(mean)) - math.log10(exact)) < 1.0 and mean.max() < 1e-15

def test_stratified_resampling_avoids_the_systematic_trap():
    """After the prior every row of candidates is the same; systematic resampling (one offset
    for the whole comb) would pick the same likelihood sample in every stratum and leave no
    spread (method.md 5.2). One update from p = 0.5 gives p' = theta_d / (theta_d + theta_fa),
    weighted by theta_d + theta_fa: its mean and variance by quadrature are the truth."""
    filt = make("particle", n_cells=1000, n_particles=50, mixing="full", n_likelihood_samples=50)
    step = (True, 0.6, 0.2, 0.05, 0.0)
    mean, variance = run(filt, [step])
    x = np.linspace(0, 1, 200001)
    density = stats.truncnorm.pdf(x, -0.6 / 0.2, 0.4 / 0.2, loc=0.6, scale=0.2) * (x + 0.05)
    density /= np.trapezoid(density, x)
    posterior = x / (x + 0.05)
    true_mean = np.trapezoid(density * posterior, x)
    true_var = np.trapezoid(density * (posterior - true_mean) ** 2, x)
    assert true_var > 5e-4
    # per cell the 50 resampled particles estimate the variance with a (N - 1) / N bias
    assert abs(variance.mean() - true_var * 49 / 50) < 4 * variance.std() / math.sqrt(variance.size) + 2e-5
    assert abs(mean.mean() - true_mean) < 4 * mean.std() / math.sqrt(mean.size) + 1e-3     # O(1/M) ratio bias


def test_systematic_resampling_of_identical_rows_collapses_onto_one_likelihood_sample():
    """The trap itself, on the references: N identical rows of M candidates laid out row by row
    (as after the prior). Systematic resampling's comb hits the same place in every row, so all
    N picks share one likelihood sample j; stratified resampling's do not."""
    rng = np.random.default_rng(13)
    n_particles, n_samples = 50, 20
    weights = np.tile(rng.random(n_samples), n_particles)[None, :]
    systematic = systematic_reference(weights, n_particles, rng)[0]
    stratified = stratified_reference(weights, n_particles, rng)[0]
    assert np.unique(systematic % n_samples).size == 1
    assert np.unique(stratified % n_samples).size > n_samples // 2
    assert (systematic // n_samples).tolist() == list(range(n_particles))      # one pick per row


def _weights(kind: str, size: int, rng: np.random.Generator) -> np.ndarray:
    """Normalised weights. ``dyadic``: counts over 2**20, so that every cumulative sum is exact
    and the total is 1.0 (filterpy assumes it; the kernel scales by the total), with many zero
    weights; ``float``: arbitrary positive weights divided by their sum."""
    if kind == "dyadic":
        return rng.multinomial(2**20, rng.dirichlet(np.full(size, 0.3))) / 2.0**20
    weights = rng.random(size)
    return weights / weights.sum()


def _feed_filterpy(monkeypatch, uniforms: np.ndarray) -> None:
    """Make filterpy's resampling draw ``uniforms``: it calls ``numpy.random.random``, imported
    into its module by name (``random(N)`` for stratified, ``random()`` for systematic)."""
    def random(size=None):
        if size is None:
            assert uniforms.size == 1
            return float(uniforms.item())
        assert size == uniforms.size
        return uniforms.ravel().copy()
    monkeypatch.setattr(filterpy_resampling, "random", random)


def _state(words):
    """A stream's state as numba returned it to Python (ints), as uint64 again."""
    return tuple(np.uint64(w) for w in words)


@pytest.mark.parametrize("kind", ["dyadic", "float"])
@pytest.mark.parametrize("size", [1, 7, 100, 1000])
def test_stratified_resampling_equals_filterpys_on_the_same_uniforms(monkeypatch, kind, size):
    for seed in range(5):
        weights = _weights(kind, size, np.random.default_rng(100 * size + seed))
        # the particle filter's kernel: it draws one uniform per stratum from its stream
        key = np.uint64(977 + seed)
        _feed_filterpy(monkeypatch, draws(0, key, 5, size, 1.0, 1.0))
        expected = filterpy_resampling.stratified_resample(weights)
        chosen = np.empty(size, dtype=np.int64)
        after = _stratified(np.cumsum(weights), size, _state(stream_seed(key, 5)), chosen)
        assert uniform(_state(after))[0] == draws(0, key, 5, size + 1, 1.0, 1.0)[size]     # it drew exactly those
        np.testing.assert_array_equal(chosen, expected)
        # and the numpy reference the tests use, on a Generator's uniforms
        _feed_filterpy(monkeypatch, np.random.default_rng(seed).random(size))
        expected = filterpy_resampling.stratified_resample(weights)
        reference = stratified_reference(weights[None, :], size, np.random.default_rng(seed))[0]
        np.testing.assert_array_equal(reference, expected)
        assert (weights[chosen] > 0).all()


@pytest.mark.parametrize("kind", ["dyadic", "float"])
@pytest.mark.parametrize("size", [1, 7, 100, 1000])
def test_systematic_reference_equals_filterpys_on_the_same_uniform(monkeypatch, kind, size):
    for seed in range(5):
        weights = _weights(kind, size, np.random.default_rng(100 * size + seed))
        _feed_filterpy(monkeypatch, np.random.default_rng(seed).random((1, 1)))
        expected = filterpy_resampling.systematic_resample(weights)
        chosen = systematic_reference(weights[None, :], size, np.random.default_rng(seed))[0]
        np.testing.assert_array_equal(chosen, expected)


def test_particle_filter_is_reproducible_from_the_seed():
    steps = history(5)
    a = run(make("particle", n_cells=100, seed=3), steps)[0]
    b = run(make("particle", n_cells=100, seed=3), steps)[0]
    c = run(make("particle", n_cells=100, seed=4), steps)[0]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_uniform_prior_and_unobserved_cells():
    filt = make("particle", n_cells=10, n_particles=400, prior="uniform")
    filt.update(CellMeasurements(np.array([3]), np.array([True]), np.array([0.7]), np.array([0.0]),
                                 np.array([0.1]), np.array([0.0]), np.ones(1, int)))
    result = filt.map()
    assert result.mean.ravel()[0] == 0.5 and result.variance.ravel()[0] == pytest.approx(1 / 12)
    # particles from U(0, 1), weighted by gamma after one hit: the mean is Bayes from the prior
    # mean 0.5, 0.7 * 0.5 / (0.7 * 0.5 + 0.1 * 0.5) = 0.875
    particles = filt.particles_of(np.array([3]))[0].ravel()
    assert abs(result.mean.ravel()[3] - 0.875) < 4 * particles.std() / math.sqrt(400)


def test_moment_filter_mean_is_the_exact_posterior():
    for seed in range(1, 9):
        steps = history(seed)
        mean, _ = run(make("moment", n_cells=1), steps)
        assert mean[0] == pytest.approx(exact_posterior(steps), rel=1e-12)


def test_moment_filter_variance_tracks_the_particle_filters():
    """1000 cells, each with its own random history of six decisions: the particle filter at
    1000 particles against the moment filter. Measured: rank correlation 0.98; where the
    variance exceeds 1e-3 the moment filter's is about 10 % lower (median ratio 0.90, 10 to 90 %
    range 0.58 to 1.20); it takes each mixture component's log-odds as Gaussian."""
    n = 1000
    rng = np.random.default_rng(5)
    particle, moment = make("particle", n_cells=n, n_particles=1000, seed=1), make("moment", n_cells=n)
    for _ in range(6):
        m = CellMeasurements(np.arange(n), rng.random(n) < 0.5, rng.uniform(0.3, 0.8, n), rng.uniform(0.05, 0.2, n),
                             rng.uniform(0.01, 0.1, n), rng.uniform(0.0, 0.02, n), np.ones(n, int))
        particle.update(m)
        moment.update(m)
    vp, vm = particle.map().variance.ravel(), moment.map().variance.ravel()
    assert stats.spearmanr(vp, vm).statistic > 0.95
    large = vp > 1e-3
    assert large.sum() > 200 and 0.8 < np.median(vm[large] / vp[large]) < 1.0



def test_digamma_and_trigamma_kernels_match_scipy():
    x = np.geomspace(1e-8, 1e8, 400)
    np.testing.assert_allclose([digamma(v) for v in x], special.digamma(x), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose([trigamma(v) for v in x], special.polygamma(1, x), rtol=1e-12)


def test_moment_kernel_matches_its_numpy_reference():
    """Detections and misses, certain and uncertain likelihoods, theta_d at the bounds."""
    n = 3000
    rng = np.random.default_rng(11)
    kernel, reference = make("moment", n_cells=n), make("moment", n_cells=n)
    for _ in range(3):
        cells = rng.permutation(n)[: n // 2]
        td = np.where(rng.random(cells.size) < 0.1, rng.choice([0.0, 1.0], cells.size), rng.random(cells.size))
        td_std = np.where(rng.random(cells.size) < 0.3, 0.0, rng.uniform(0.0, 0.4, cells.size))
        tf = rng.uniform(1e-7, 0.1, cells.size)
        tf_std = np.where(rng.random(cells.size) < 0.5, 0.0, tf * rng.uniform(0.0, 0.5, cells.size))
        m = CellMeasurements(cells, rng.random(cells.size) < 0.4, td, td_std, tf, tf_std, np.ones(cells.size, int))
        kernel.update(m)
        moment_update_reference(reference, m)
    for name in ("log_odds", "mean_occupied", "var_occupied", "mean_empty", "var_empty"):
        np.testing.assert_allclose(getattr(kernel.cells, name), getattr(reference.cells, name), rtol=1e-9, atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(kernel.cells.observations, reference.cells.observations)


def test_the_moment_kernels_memo_changes_no_bit():
    """Repeated likelihoods (a real scan has few distinct ones) mixed with unique ones, slots shared."""
    from radarmap_plugins.filters.moment_kernels import moment_update

    n = 20_000
    rng = np.random.default_rng(12)
    few = lambda values: rng.choice(values, n)  # noqa: E731
    td = np.where(rng.random(n) < 0.7, few(rng.random(5)), rng.random(n))
    td_std = np.where(rng.random(n) < 0.7, few([0.0, 0.3396, 0.05]), rng.uniform(0, 0.4, n))
    tf = np.where(rng.random(n) < 0.7, few([1e-6, 1.7e-5, 2.3e-3]), rng.uniform(1e-7, 0.1, n))
    tf_std = np.where(rng.random(n) < 0.5, 0.0, tf * rng.uniform(0.0, 0.5, n))
    detected = rng.random(n) < 0.3
    sums = []
    for memo in (True, False):
        state = [np.zeros(n) for _ in range(5)] + [np.zeros(n, np.int32)]
        for _ in range(2):
            moment_update(*state, np.arange(n, dtype=np.int64),
                          detected, td, td_std, tf, tf_std, memo)
        sums.append(state)
    for with_memo, without in zip(*sums):
        np.testing.assert_array_equal(with_memo, without)


def test_gauss_hermite_sigmoid_moments_against_quadrature():
    """24 nodes are exact to 1e-10 up to a log-odds deviation of 1 and to 6e-6 at 2 (measured);
    the error grows beyond (about 2e-4 at 3, 7e-4 at 4, 5e-3 at 6), where the logistic's poles at
    +-i pi are near the scaled nodes: the filter's variance is least accurate there."""
    from scipy import integrate

    from radarmap_plugins.filters.moment import sigmoid_moments

    location = np.array([-30.0, -3.0, 0.0, 0.7, 4.0, 25.0])
    variance = np.array([4.0, 0.0, 1.0, 4.0, 0.25, 2.0])
    first, second = sigmoid_moments(location, variance)
    for mu, var, e1, e2 in zip(location, variance, first, second):
        if var == 0:
            assert e1 == pytest.approx(expit(mu), abs=1e-15) and e2 == pytest.approx(expit(mu) ** 2, abs=1e-15)
            continue
        density = stats.norm(mu, math.sqrt(var)).pdf
        for power, value in ((1, e1), (2, e2)):
            exact = integrate.quad(lambda x: expit(x) ** power * density(x), mu - 12 * math.sqrt(var),
                                   mu + 12 * math.sqrt(var), limit=200, epsabs=1e-13)[0]
            assert value == pytest.approx(exact, abs=1e-5 if var > 1 else 1e-10)


def test_the_compiled_sigmoid_moments_equal_numpys_bit_for_bit():
    """The moment filter's map() runs the compiled form; numpy's row sums are pairwise, which the
    kernel reproduces (any other order differs in the last bit for about 60 % of the cells)."""
    from radarmap_plugins.filters.moment import hermite_rule, sigmoid_moments
    from radarmap_plugins.filters.moment_kernels import sigmoid_moments_compiled

    rng = np.random.default_rng(7)
    n = 30_000
    location = np.concatenate([rng.normal(0.0, 20.0, n), [-800.0, 800.0, 0.0]])
    variance = np.concatenate([rng.exponential(5.0, n), [1.0, 1.0, 0.0]])
    variance[:n:7] = 0.0
    expected = sigmoid_moments(location, variance)
    for got, want in zip(sigmoid_moments_compiled(location, variance, *hermite_rule()), expected):
        np.testing.assert_array_equal(got, want)
    # shorter rules take the other branches of the pairwise sum
    for h in (5, 8, 13):
        nodes, weights = np.polynomial.hermite_e.hermegauss(h)
        weights = weights / weights.sum()
        s = expit(location[:1000, None] + np.sqrt(variance[:1000])[:, None] * nodes)
        got = sigmoid_moments_compiled(location[:1000], variance[:1000], nodes, weights)
        np.testing.assert_array_equal(got[0], np.sum(s * weights, axis=1))
        np.testing.assert_array_equal(got[1], np.sum(s * s * weights, axis=1))


def test_the_memo_tells_apart_keys_that_share_a_slot():
    from radarmap_plugins.filters.moment_kernels import (
        MEMO_SLOTS,
        _detection_terms,
        memo_slot,
        _remembered,
    )

    x, y = 0.4358, 0.3396
    slot = memo_slot.py_func(x, y, True)
    near = x + 1e-9 * np.arange(1, 200_000)
    other_x = next(v for v in near if memo_slot.py_func(v, y, True) == slot)
    other_y = next(v for v in y + 1e-9 * np.arange(1, 200_000) if memo_slot.py_func(x, v, True) == slot)
    keys, values = np.full((MEMO_SLOTS, 3), np.nan), np.empty((MEMO_SLOTS, 5))
    for key in [(x, y, True), (other_x, y, True), (x, other_y, True), (x, y, False), (x, y, True)] * 2:
        assert _remembered(keys, values, *key, _detection_terms) == _detection_terms(*key)


def brute_force_dempster(m1: dict, m2: dict) -> dict:
    """Dempster's rule over the power set of {O, E}, by enumeration."""
    sets = {"O": {"O"}, "E": {"E"}, "T": {"O", "E"}}
    combined = {"O": 0.0, "E": 0.0, "T": 0.0}
    conflict = 0.0
    for (a, ma), (b, mb) in itertools.product(m1.items(), m2.items()):
        meet = sets[a] & sets[b]
        if not meet:
            conflict += ma * mb
        else:
            combined[next(k for k, v in sets.items() if v == meet)] += ma * mb
    return {k: v / (1 - conflict) for k, v in combined.items()} | {"K": conflict}


def test_dempster_rule_against_enumeration_and_a_hand_example():
    # m1: 0.8 occupied, 0.2 ignorance; m2: 0.6 empty, 0.4 ignorance -> K = 0.48
    o, e, t, k = dempster((np.array([0.8]), np.array([0.0]), np.array([0.2])),
                          (np.array([0.0]), np.array([0.6]), np.array([0.4])))
    assert (o[0], e[0], t[0], k[0]) == pytest.approx((0.32 / 0.52, 0.12 / 0.52, 0.08 / 0.52, 0.48))
    rng = np.random.default_rng(9)
    for _ in range(50):
        a, b = rng.dirichlet(np.ones(3)), rng.dirichlet(np.ones(3))
        got = dempster(tuple(np.array([v]) for v in a), tuple(np.array([v]) for v in b))
        expected = brute_force_dempster(dict(zip("OET", a)), dict(zip("OET", b)))
        assert [float(g[0]) for g in got] == pytest.approx([expected[k] for k in "OETK"])
        assert float(got[0][0] + got[1][0] + got[2][0]) == pytest.approx(1.0)


def test_sensor_masses_and_the_evidential_filter():
    o, e, t = sensor_masses(np.array([True, False]), np.array([0.8, 0.8]), np.array([0.1, 0.1]))
    assert (o[0], e[0], t[0]) == pytest.approx((1 - 0.1 / 0.8, 0.0, 0.1 / 0.8))
    assert (o[1], e[1], t[1]) == pytest.approx((0.0, 1 - 0.2 / 0.9, 0.2 / 0.9))
    filt = make("evidential", n_cells=3)
    result = filt.map()
    assert np.all(result.mean == 0.5) and np.all(result.layers["m_ignorance"] == 1.0)   # total ignorance
    cells = np.array([0, 1])
    for z in (True, False):
        filt.update(CellMeasurements(cells, np.full(2, z), np.full(2, 0.8), np.zeros(2), np.full(2, 0.1),
                                     np.zeros(2), np.ones(2, int)))
    result = filt.map()
    m_o, m_e, m_t = (result.layers[k].ravel()[0] for k in ("m_occupied", "m_empty", "m_ignorance"))
    expected = brute_force_dempster({"O": 0.875, "E": 0.0, "T": 0.125}, {"O": 0.0, "E": 1 - 0.2 / 0.9, "T": 0.2 / 0.9})
    assert (m_o, m_e, m_t) == pytest.approx((expected["O"], expected["E"], expected["T"]))
    assert result.mean.ravel()[0] == pytest.approx(m_o + m_t / 2)
    assert result.variance.ravel()[0] == pytest.approx(m_t**2 / 12)
    assert result.layers["conflict"].ravel()[0] == pytest.approx(expected["K"])
    assert result.observations.ravel().tolist() == [2, 2, 0]


def test_evidential_filter_stays_a_mass_function_through_long_opposing_sequences():
    """60 strong detections then 40 misses, and random sequences, against Dempster's rule in exact
    rational arithmetic: before the fix the rounding of near-certain cells was amplified by
    1 / (1 - K) on every miss and the pignistic mean reached 1.375."""
    from fractions import Fraction

    rng = np.random.default_rng(4)
    sequences = [np.r_[np.ones(60, bool), np.zeros(40, bool)]] + [rng.random(100) < 0.5 for _ in range(3)]
    filt = make("evidential", n_cells=len(sequences))
    exact = [(Fraction(0), Fraction(0), Fraction(1)) for _ in sequences]
    cells = np.arange(len(sequences))
    for t in range(100):
        z = np.array([s[t] for s in sequences])
        theta_d = np.full(cells.size, 0.9)
        theta_fa = np.full(cells.size, 1e-6)
        filt.update(CellMeasurements(cells, z, theta_d, np.zeros(cells.size), theta_fa,
                                     np.zeros(cells.size), np.ones(cells.size, int)))
        for i, (a_o, a_e, a_t) in enumerate(exact):
            l_o = Fraction(0.9) if z[i] else 1 - Fraction(0.9)
            l_e = Fraction(1e-6) if z[i] else 1 - Fraction(1e-6)
            b_t = min(l_o, l_e) / max(l_o, l_e)
            b_o, b_e = (1 - b_t, Fraction(0)) if l_o >= l_e else (Fraction(0), 1 - b_t)
            n = (a_o * b_o + a_o * b_t + a_t * b_o, a_e * b_e + a_e * b_t + a_t * b_e, a_t * b_t)
            exact[i] = tuple(v / sum(n) for v in n)
        masses = np.stack([filt.cells.m_occupied, filt.cells.m_empty, filt.cells.m_ignorance])
        assert np.all(masses >= 0) and np.allclose(masses.sum(axis=0), 1.0, rtol=0, atol=1e-12)
    mean = filt.map().mean.ravel()
    expected = [float(o + t / 2) for o, _, t in exact]
    assert np.all((mean >= 0) & (mean <= 1))
    assert mean == pytest.approx(expected, abs=1e-9)


def test_the_kernels_truncated_gaussian_sampler_is_exact():
    """Both of its ways: rejection of ziggurat normals where [0, 1] holds at least 1/4 of the
    Gaussian's mass, inversion of the distribution function where it holds less."""
    import numba
    from radarmap_plugins.filters.particle_kernels import (
        _REJECT_ABOVE,
        _truncated_normal,
        _truncation,
    )

    @numba.njit
    def draw(mean, std, n, key):
        out = np.empty(n)
        low, span = _truncation(mean, std)
        state = stream_seed(key, 0)
        for i in range(n):
            out[i], state = _truncated_normal(mean, std, low, span, state)
        return out, span

    ways = set()
    for k, (mean, std) in enumerate(((1e-4, 6e-4), (0.6, 0.15), (0.98, 0.1), (0.0, 0.3), (0.5, 2.5), (1.0, 6.0))):
        reference = stats.truncnorm(-mean / std, (1 - mean) / std, loc=mean, scale=std)
        sample, span = draw(mean, std, 100_000, np.uint64(12 + k))
        ways.add(span >= _REJECT_ABOVE)
        assert stats.kstest(sample, reference.cdf).pvalue > 1e-3
    assert ways == {True, False}


def _kernel_inputs(n_particles, storage, seed):
    """Cells for the kernels' bit-for-bit tests, in every sampling regime: theta_d by rejection,
    by inversion (little of its Gaussian in [0, 1]) and fixed; theta_fa fixed and Beta; cells
    whose gamma is 0; particles stored on both sides of 1/2 (and a -0)."""
    rng = np.random.default_rng(seed)
    n_rows, n = 3000, 2500
    p = rng.choice([0.0, 1e-300, 0.3, 0.5, 0.9, 1.0 - 1e-12, 1.0], size=(n_rows, n_particles))
    p = np.where(rng.random(p.shape) < 0.5, p, rng.random(p.shape))
    particles = encode(p).astype(storage)
    particles[0, 0] = -0.0
    weights = rng.random((n_rows, n_particles)).astype(np.float32)
    weights /= weights.sum(axis=1, keepdims=True)
    rows = rng.permutation(n_rows)[:n]
    detected = rng.random(n) < 0.4
    theta_d = rng.choice([0.0, 0.05, 0.436, 0.9, 1.0, 1.3, -0.4], size=n)
    theta_d_std = rng.choice([0.0, 1e-4, 0.05, 0.34, 2.0], size=n)
    theta_fa = rng.choice([0.0, 1e-6, 0.01, 0.3], size=n)
    theta_fa_std = np.where(rng.random(n) < 0.5, 0.0, 0.5 * theta_fa)
    # gamma 0: a detection that theta_d = 0 and theta_fa = 0 both rule out
    theta_d[:20], theta_d_std[:20], theta_fa[:20], theta_fa_std[:20], detected[:20] = 0.0, 0.0, 0.0, 0.0, True
    regimes = set()
    for mean, std in zip(theta_d, theta_d_std):
        span = stats.norm.cdf((1 - mean) / std) - stats.norm.cdf(-mean / std) if std > 0 else 0.0
        regimes.add("fixed" if std == 0 else "rejection" if span >= 0.25 else "inversion")
    assert regimes == {"fixed", "rejection", "inversion"}
    return particles, weights, (rows, detected, theta_d, theta_d_std, theta_fa, theta_fa_std)


def _assert_same_bits(a, b):
    bits = f"u{a.itemsize}"
    np.testing.assert_array_equal(a.view(bits), b.view(bits))


@pytest.mark.parametrize("n_particles, resample_below, storage", [(64, 0.5, np.float64), (7, 1.0, np.float64),
                                                                  (100, 0.0, np.float64), (64, 0.5, np.float32)])
def test_the_paired_kernel_equals_drawing_and_updating_one_particle_at_a_time(n_particles, resample_below, storage):
    """The kernel draws a cell's likelihoods first (theta_d's rejections without a branch where
    theta_fa is fixed) and then takes every particle's Bayes step as selects; bit for bit the
    particle-by-particle loop with the branching Bayes step it replaced, in every regime."""
    from radarmap_plugins.filters.particle_kernels import paired_update

    particles, weights, cells = _kernel_inputs(n_particles, storage, 29)
    start = particles.copy()
    expected_p, expected_w = particles.copy(), weights.copy()
    for key in (np.uint64(3), np.uint64(2**63 + 11), np.uint64(77)):
        paired_update(particles, weights, *cells, resample_below, key)
        paired_update_one_draw_at_a_time(expected_p, expected_w, *cells, resample_below, key)
        _assert_same_bits(particles, expected_p)
        _assert_same_bits(weights, expected_w)
    assert not np.array_equal(expected_p, start)


@pytest.mark.parametrize("n_particles, n_samples, storage", [(20, 5, np.float64), (7, 1, np.float64),
                                                             (20, 5, np.float32)])
def test_the_full_mixing_kernel_equals_its_pair_by_pair_loop(n_particles, n_samples, storage):
    """The kernel takes a cell's pairs through the Bayes step (as selects) before it sums their
    weights; bit for bit the loop that summed beside each pair, with the branching Bayes step."""
    from radarmap_plugins.filters.particle_kernels import full_update

    particles, weights, cells = _kernel_inputs(n_particles, storage, 31)
    weights[:] = np.float32(1.0 / n_particles)
    start = particles.copy()
    expected_p, expected_w = particles.copy(), weights.copy()
    for key in (np.uint64(5), np.uint64(2**64 - 1)):
        full_update(particles, weights, *cells, n_samples, key)
        full_update_one_pair_at_a_time(expected_p, expected_w, *cells, n_samples, key)
        _assert_same_bits(particles, expected_p)
        _assert_same_bits(weights, expected_w)
    assert not np.array_equal(expected_p, start)


def test_the_particle_filters_compiled_mean_at_equals_the_weighted_mean_of_its_particles():
    n = 400
    particle = make("particle", n_cells=n, n_particles=50)
    rng = np.random.default_rng(13)
    cells = rng.permutation(n)[:300]
    m = CellMeasurements(cells, rng.random(cells.size) < 0.4, rng.uniform(0.2, 0.9, cells.size),
                         np.full(cells.size, 0.1), np.full(cells.size, 1e-3), np.zeros(cells.size),
                         np.ones(cells.size, int))
    for _ in range(3):
        particle.update(m)
    query = np.arange(n)
    rows = particle.cells.row[query]
    p = np.where(np.signbit(particle._particles.values), 1.0 + particle._particles.values, particle._particles.values)
    w = particle._weights.values.astype(float)
    expected = np.full(n, 0.5)
    seen = rows >= 0
    expected[seen] = np.sum(w[rows[seen]] * p[rows[seen]], axis=1) / np.sum(w[rows[seen]], axis=1)
    assert seen.sum() == 300
    np.testing.assert_allclose(particle.mean_at(query), expected, rtol=1e-13, atol=1e-15)


def test_float32_particles_decode_in_float64_in_the_map_as_in_mean_at():
    """Near-certain cells: 1 - p is held to float32's relative precision, which the map keeps
    (1 + stored in float32 rounded them all to 1)."""
    n = 4
    particle = make("particle", n_cells=n, n_particles=20, storage="float32")
    hits = CellMeasurements(np.arange(n), np.ones(n, bool), np.full(n, 0.9), np.zeros(n), np.full(n, 1e-3),
                            np.zeros(n), np.ones(n, int))
    for k in range(n):
        particle.update(CellMeasurements(*(np.asarray(v)[k:] for v in (hits.cells, hits.detected, hits.theta_d,
                                                                         hits.theta_d_std, hits.theta_fa,
                                                                         hits.theta_fa_std, hits.n_bins))))
    from_map = 1.0 - particle.map().mean.ravel()
    from_mean_at = 1.0 - particle.mean_at(np.arange(n))
    np.testing.assert_allclose(from_map, from_mean_at, rtol=1e-6, atol=1e-15)
    assert np.all(from_map > 0.0) and from_map[-1] < 1e-9       # four hits: 1 - p about 1.9e-12


@pytest.mark.parametrize("theta_fa, theta_fa_std", [(0.0, 1e-3), (1e-3, 1e-170)])
def test_edge_false_alarm_likelihoods_are_taken_as_fixed_by_both_filters(theta_fa, theta_fa_std):
    """A theta_fa of 0 with a spread (no Beta has that mean), and a spread whose square
    underflows: a fixed theta_fa, as the exact posterior has it (the moment kernel divided by
    zero; the particle filter drew from Beta(1e-9, 1e-9), 0 or 1)."""
    n = 200
    step = (True, 0.5, 0.1, theta_fa, theta_fa_std)
    exact = 1.0 if theta_fa == 0.0 else exact_posterior([step])       # a detection empty cells never give
    moment, _ = run(make("moment", n_cells=n), [step])
    particle, _ = run(make("particle", n_cells=n, n_particles=50), [step])
    # (the moment filter's logarithms floor theta_fa at 1e-12)
    np.testing.assert_allclose(moment, exact, rtol=1e-12, atol=1e-11 if theta_fa == 0.0 else 0.0)
    assert abs(particle.mean() - exact) < 4 * particle.std() / math.sqrt(n) + 1e-12


def test_the_moment_variance_never_exceeds_what_a_probability_of_its_mean_can_have():
    """theta_fa's Beta twice as wide as its mean (shape below 1): the Gaussian log-odds claimed a
    variance of 5.7e-4 after two detections where Monte Carlo gives 2e-10 and p(1 - p) is 2.8e-6."""
    steps = [(True, 0.5, 0.1, 1e-3, 2e-3)] * 2
    mean, variance = run(make("moment", n_cells=1), steps)
    assert mean[0] == pytest.approx(exact_posterior(steps), rel=1e-12)
    assert 0.0 <= variance[0] <= mean[0] * (1.0 - mean[0])


@pytest.mark.parametrize("kind, params", [("particle", {"n_particles": 8}),
                                          ("particle", {"n_particles": 8, "mixing": "full"}),
                                          ("particle", {"n_particles": 8, "storage": "float32"}),
                                          ("evidential", {})], ids=["paired", "full", "float32", "evidential"])
def test_a_cell_made_certain_is_still_brought_back_by_the_opposite_evidence(kind, params):
    """Strong detections (theta_d 0.9, theta_fa 1e-6) multiply the odds by 9e5 each: after about
    55 the particles' stored 1 - p, and the evidential filter's m(Theta), underflowed to 0, p = 1
    exactly, and nothing moved the cell again (the same from misses the other way). Now the
    smallest normal number floors them. Exact Bayes: 1.8e-63 after 60 detections and 420 misses,
    and 1 after 330 misses and 60 detections; measured now, 4.5e-113 and 1 (the floor acts as a
    bound of the log-odds at 708); before, 1 and 0."""
    detections = [(True, 0.9, 0.0, 1e-6, 0.0)] * 60
    misses = [(False, 0.9, 0.0, 1e-6, 0.0)]
    filt = make(kind, n_cells=4, **params)
    run(filt, detections + misses * 420)
    assert np.all(filt.map().mean < 1e-30)
    filt = make(kind, n_cells=4, **params)
    run(filt, misses * 330 + detections)
    assert np.all(filt.map().mean > 0.99)


def test_a_theta_fa_spread_beyond_a_betas_is_drawn_from_the_widest_beta_of_its_mean():
    """theta_fa 0.01 with a std of 0.2, beyond the largest a Beta of mean 0.01 has (0.0995): the
    Beta's two shapes were both floored, a Beta(1e-9, 1e-9) of mean 0.5 whatever the mean, and
    one detection gave the particle filter 0.617 where exact Bayes with the mean gives 0.9877.
    Now the widest Beta of the mean (0.999 of that std): measured 0.9887 paired and full, over
    4000 cells of 16 particles (standard errors 0.0004 and 0.0006; 16 particles' weighted mean
    is a ratio estimate, off by about 0.001); the bound, 0.005, is far from the 0.37 before."""
    step = (True, 0.8, 0.0, 0.01, 0.2)
    exact = exact_posterior([step])
    for params in ({"n_particles": 16}, {"n_particles": 16, "mixing": "full"}):
        filt = make("particle", n_cells=4000, **params)
        run(filt, [step])
        assert filt.map().mean.mean() == pytest.approx(exact, abs=0.005), params


def test_certain_likelihoods_give_a_finite_log_odds_without_clamps():
    """theta_d 1 and theta_fa 0 are allowed: a detection then a miss added +inf and -inf, and the
    unclamped log-odds map was NaN. Each logarithm is now at least log(1e-300)."""
    filt = make("binary_bayes", n_cells=4, clamp_min=None, clamp_max=None)
    run(filt, [(True, 1.0, 0.0, 0.0, 0.0), (False, 1.0, 0.0, 0.0, 0.0)])
    mean = filt.map().mean
    assert np.all(np.isfinite(mean)) and np.all((mean >= 0) & (mean <= 1))
