"""The built-in components of the classical pipeline: exponential noise, the fixed-threshold
detector, deterministic likelihoods and the binary Bayes filter.

Statistical tolerances are four binomial standard deviations, ``4 sqrt(n p (1 - p))``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from scipy.special import expit, logit

import radarmap
from radarmap import BuildContext, CellMeasurements, ConfigError, GridSpec
from radarmap_plugins.detectors.fixed import fixed_pd, fixed_threshold, median_noise_power
from radarmap_plugins.filters.binary_bayes import log_likelihood_ratio
from radarmap_plugins.sources.radar_model import draw_power


def within_binomial(count: int, n: int, p: float, sigmas: float = 4.0) -> bool:
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1 - p))


def test_fixed_threshold_has_the_design_pfa_in_closed_form():
    for pfa, mu in [(1e-3, 1.0), (1e-6, 7.5), (0.2, 0.01)]:
        assert stats.expon.sf(fixed_threshold(pfa, mu), scale=mu) == pytest.approx(pfa, rel=1e-12)


def test_fixed_detector_empirical_pfa_known_and_estimated_noise():
    rng = np.random.default_rng(10)
    mu, pfa = 3.0, 1e-3
    noise = rng.exponential(mu, size=(500, 4000))
    for params in ({"noise_power": mu}, {}):
        detector = radarmap.create("detector", {"type": "fixed", "pfa": pfa, **params})
        detections = detector.detect(noise)
        assert within_binomial(int(detections.mask.sum()), noise.size, pfa)
        assert detections.mask.shape == noise.shape and detections.tested.all()
    estimate, n = median_noise_power(noise)
    assert n == math.ceil(noise.size / 7)
    assert estimate == pytest.approx(mu, rel=4 / math.sqrt(n) / math.log(2))


def test_fixed_detector_swerling1_pd_matches_the_closed_form():
    rng = np.random.default_rng(11)
    pfa, n = 1e-3, 200_000
    detector = radarmap.create("detector", {"type": "fixed", "pfa": pfa, "noise_power": 2.0})
    for snr_db in (3.0, 10.0, 20.0):
        snr = 10 ** (snr_db / 10)
        power = draw_power(np.full((1, n), snr), 2.0, 0.0, rng)
        pd = float(detector.pd(snr))
        assert pd == pytest.approx(pfa ** (1 / (1 + snr)))
        assert within_binomial(int(detector.detect(power).mask.sum()), n, pd)
    # Swerling I, N = 24-independent value of method.md 3.1: Pd_fixed = 0.8722 at 20 dB, Pfa 1e-6
    assert float(fixed_pd(100.0, 1e-6)) == pytest.approx(0.8722, abs=5e-5)


def test_exponential_noise_model_whitens_by_identity_and_samples_its_distribution():
    model = radarmap.create("noise_model", "exponential")
    power = np.random.default_rng(0).exponential(1.0, (3, 5))
    assert model.whiten(power, np.arange(5.0)) is power
    sample = model.sample((200_000,), np.random.default_rng(12), mean_power=2.5)
    assert stats.kstest(sample, stats.expon(scale=2.5).cdf).pvalue > 1e-3
    assert model.fixed_pfa(np.array([0.0, 2.5]), 2.5) == pytest.approx([1.0, math.exp(-1)])


def test_fixed_pd_likelihoods():
    detector = radarmap.create("detector", {"type": "fixed", "pfa": 1e-4})
    detections = detector.detect(np.ones((2, 3)))
    estimator = radarmap.create("likelihood", {"type": "fixed_pd", "pd": 0.6})
    lik = estimator.estimate(np.ones((2, 3)), detections, detector)
    assert float(lik.theta_d) == 0.6 and float(lik.theta_fa) == 1e-4
    assert float(lik.theta_d_std) == 0 and float(lik.theta_fa_std) == 0
    low = radarmap.create("likelihood", {"type": "fixed_pd", "pd": 1e-5})
    with pytest.raises(ConfigError, match=r"likelihood.pd: 1e-05 is not above the detector's pfa 0.0001"):
        low.estimate(np.ones((2, 3)), detections, detector)


def measurements(cells, detected, theta_d, theta_fa):
    n = len(cells)
    return CellMeasurements(np.asarray(cells), np.asarray(detected, bool), np.full(n, theta_d), np.zeros(n),
                            np.full(n, theta_fa), np.zeros(n), np.ones(n, int))


def make_filter(**params):
    context = BuildContext(grid=GridSpec(resolution_m=1.0, size_m=(4.0, 1.0)), rng=np.random.default_rng(0))
    return radarmap.create("filter", {"type": "binary_bayes", **params}, context=context)


def test_binary_bayes_equals_the_bayes_product():
    rng = np.random.default_rng(13)
    decisions = rng.random(25) < 0.4
    theta_d, theta_fa = 0.75, 0.05
    bayes = make_filter(clamp_min=None, clamp_max=None)
    for z in decisions:
        bayes.update(measurements([1], [z], theta_d, theta_fa))
    l1 = np.prod(np.where(decisions, theta_d, 1 - theta_d))
    l0 = np.prod(np.where(decisions, theta_fa, 1 - theta_fa))
    posterior = l1 * 0.5 / (l1 * 0.5 + l0 * 0.5)
    result = bayes.map()
    assert result.mean[0, 1] == pytest.approx(posterior, rel=1e-9)
    assert result.variance[0, 1] == pytest.approx(posterior * (1 - posterior), rel=1e-9)
    assert result.observations.tolist() == [[0, 25, 0, 0]]
    assert result.mean[0, 0] == 0.5 and "Bernoulli" in result.variance_meaning
    np.testing.assert_allclose(log_likelihood_ratio(np.array([True, False]), np.full(2, theta_d), np.full(2, theta_fa)),
                               [math.log(theta_d / theta_fa), math.log((1 - theta_d) / (1 - theta_fa))])


def test_clamping_reproduces_octomap():
    # theta_d = 7/15, theta_fa = 1/5 give OctoMap's increments logit(0.7) on a hit and logit(0.4) on a miss
    octomap = make_filter()
    for _ in range(10):
        octomap.update(measurements([2], [True], 7 / 15, 1 / 5))
    assert octomap.cells.log_odds[2] == pytest.approx(3.511, abs=1e-3)    # pyoctomap: 10 hits -> 3.511
    for _ in range(30):
        octomap.update(measurements([2], [False], 7 / 15, 1 / 5))
    assert octomap.cells.log_odds[2] == pytest.approx(-2.0, abs=1e-3)     # 30 misses -> -2.000
    octomap.update(measurements([2], [True], 7 / 15, 1 / 5))
    assert octomap.cells.log_odds[2] == pytest.approx(-2.0 + logit(0.7), abs=1e-3)
    assert octomap.map().mean[0, 2] == pytest.approx(expit(-2.0 + logit(0.7)), abs=1e-4)


@pytest.mark.parametrize("low, high", [(-2.0, 3.5), (-np.inf, np.inf)])
def test_the_compiled_binary_bayes_update_is_numpys_bit_for_bit(low, high):
    """Repeated and unique likelihoods, hits and misses, a broadcast row, clamped cells and NaN,
    cells in shuffled order; the memo changes no bit. numpy's arithmetic with libm's logarithms
    bit for bit, and within a few units in the last place of numpy's own (where numpy uses its
    vector logarithms, AVX-512, their last bits differ)."""
    from reference import libm

    from radarmap_plugins.filters.binary_bayes_kernels import add_log_likelihood_ratios

    def libm_log_likelihood_ratio(detected, theta_d, theta_fa):
        # binary_bayes.log_likelihood_ratio's expressions, with libm's logarithms
        hit = libm.log(theta_d) - libm.log(theta_fa)
        miss = libm.log1p(-theta_d) - libm.log1p(-theta_fa)
        return np.where(detected, hit, miss)

    n, n_pool = 30_000, 50_000
    rng = np.random.default_rng(21)
    theta_d = np.where(rng.random(n) < 0.7, rng.choice(rng.uniform(0.01, 0.99, 6), n), rng.uniform(1e-9, 1 - 1e-9, n))
    theta_fa = np.where(rng.random(n) < 0.7, rng.choice([1e-6, 1.7e-5, 2.3e-3], n), rng.uniform(1e-9, 0.5, n))
    theta_fa[:3] = np.nan
    detected = rng.random(n) < 0.3
    cells = rng.permutation(n_pool)[:n]
    start = rng.normal(0.0, 3.0, n_pool)
    expected = start.copy()
    expected[cells] = np.clip(expected[cells] + libm_log_likelihood_ratio(detected, theta_d, theta_fa), low, high)
    counts = np.zeros(n_pool, np.int32)
    counts[cells] = 1
    for memo in (True, False):
        log_odds, observations = start.copy(), np.zeros(n_pool, np.int32)
        add_log_likelihood_ratios(log_odds, observations, cells, detected, theta_d, theta_fa, low, high, memo)
        np.testing.assert_array_equal(log_odds, expected)
        np.testing.assert_array_equal(observations, counts)
    by_numpy = start.copy()
    by_numpy[cells] = np.clip(by_numpy[cells] + log_likelihood_ratio(detected, theta_d, theta_fa), low, high)
    np.testing.assert_allclose(log_odds, by_numpy, rtol=1e-14, atol=1e-14)
    assert np.isnan(log_odds[cells[:3]]).all() and np.isfinite(log_odds[cells[3:]]).all()
    one = np.broadcast_to(0.3, (n,))                   # a likelihood the same for every cell
    log_odds = start.copy()
    add_log_likelihood_ratios(log_odds, observations, cells, detected, one, theta_fa, low, high)
    expected = start.copy()
    expected[cells] = np.clip(expected[cells] + libm_log_likelihood_ratio(detected, np.full(n, 0.3), theta_fa), low,
                              high)
    np.testing.assert_array_equal(log_odds, expected)


@pytest.mark.parametrize("params, message", [
    ({"p_prior": 1.0}, "filter.p_prior: must be in (0, 1), got 1.0"),
    ({"clamp_max": 0.3}, "filter.clamp_max: 0.3 is below p_prior 0.5"),
])
def test_binary_bayes_params(params, message):
    with pytest.raises(ConfigError) as info:
        make_filter(**params)
    assert str(info.value) == message
