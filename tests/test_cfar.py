"""CFAR detectors and noise models: published values, closed forms, Monte Carlo, brute force.

Monte Carlo tolerances are four standard errors: binomial ``sqrt(n p (1 - p))`` for rates, the
sample's own standard error for means. Seeds are fixed, so every check is reproducible.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from scipy.special import comb

import radarmap
from radarmap import ConfigError
from radarmap_plugins.detectors import cfar_theory as theory
from radarmap_plugins.detectors.windows import half_window_sums, ordered_statistic, window_sizes
from radarmap_plugins.sources.radar_model import draw_power

from reference.cfar import half_window_sums_reference, log_so_term_reference, ordered_statistic_reference

DETECTORS = ["fixed", "ca", "os", "go", "so"]
CFAR = ["ca", "os", "go", "so"]


def binomial_ok(count: int, n: int, p: float, sigmas: float = 4.0) -> bool:
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1 - p))


def detector(name: str, **params):
    if name == "fixed":
        params = {k: v for k, v in params.items() if k in ("pfa", "noise_power")}
    elif name != "os":
        params.pop("rank", None)
    params.pop("noise_power", None) if name != "fixed" else None
    return radarmap.create("detector", {"type": name, **params})


# -- published and regression values (method.md 3.1) ------------------------------------------

TABLE = [  # N, k, Pfa, alpha_CA, T_OS, T_GO and T_SO on half-sums
    (16, 12, 1e-3, 8.6388, 7.4214, 0.93591, 1.57496),
    (20, 15, 1e-3, 8.2508, 6.8554, 0.72397, 1.12761),
    (24, 18, 1e-4, 11.2272, 9.3408, 0.83375, 1.27783),
    (24, 18, 1e-6, 18.6787, 16.2933, 1.40033, 2.34970),
    (32, 24, 1e-3, 7.7100, 6.0863, 0.43250, 0.59809),
    (32, 24, 1e-6, 17.2776, 14.3985, 0.98276, 1.47541),
]


@pytest.mark.parametrize("n, k, pfa, alpha, t_os, t_go, t_so", TABLE)
def test_threshold_factors_match_the_regression_table(n, k, pfa, alpha, t_os, t_go, t_so):
    half = n // 2
    assert float(theory.ca_factor(pfa, n)) == pytest.approx(alpha, abs=5e-5)
    assert theory.os_factor(pfa, n, k) == pytest.approx(t_os, abs=5e-5)
    # our GO/SO factors multiply half-window means: divide by n to compare with half-sums
    assert theory.go_factor(pfa, half, half) / half == pytest.approx(t_go, abs=5e-6)
    assert theory.so_factor(pfa, half, half) / half == pytest.approx(t_so, abs=5e-6)


def test_richards_published_os_value():
    # Richards, Fundamentals of Radar Signal Processing, 6.5.3: N = 20, k = 15, T = 6.857 gives 1e-3
    assert math.exp(float(theory.os_log_pfa(6.857, 20, 15))) == pytest.approx(1e-3, rel=2e-3)
    assert theory.os_factor(1e-3, 20, 15) == pytest.approx(6.8554, abs=5e-5)


def test_os_log_pfa_of_one_window_equals_the_whole_array_path_bit_for_bit():
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 80))
        k = int(rng.integers(1, n + 1))
        factor = float(rng.choice([0.0, rng.uniform(0.0, 3.0), 10.0 ** rng.uniform(-3.0, 4.0)]))
        one = theory.os_log_pfa(factor, n, k)
        as_array = theory.os_log_pfa(np.array([factor]), n, k)[0]       # the loop over ranks
        assert np.ndim(one) == 0 and np.float64(one).view(np.uint64) == np.float64(as_array).view(np.uint64)


def test_swerling1_detection_probabilities_and_kanter():
    snr = 100.0    # 20 dB, N = 24, k = 18, Pfa = 1e-6 (method.md 3.1)
    assert float(theory.swerling1_pd(theory.ca_pfa, theory.ca_factor(1e-6, 24), snr, 24)) == pytest.approx(0.8317, abs=5e-5)
    t = theory.os_factor(1e-6, 24, 18)
    assert math.exp(float(theory.os_log_pfa(t / (1 + snr), 24, 18))) == pytest.approx(0.8086, abs=5e-5)
    s = theory.kanter_required_snr(0.9, 1e-6, 16)
    assert s == pytest.approx(206.6, abs=0.05)
    assert float(theory.swerling1_pd(theory.ca_pfa, theory.ca_factor(1e-6, 16), s, 16)) == pytest.approx(0.9, abs=1e-9)


def test_so_with_equal_halves_is_methods_half_sum_formula():
    for n, t_sum in [(8, 0.6), (12, 1.3), (16, 0.2)]:
        method = 2 * sum(comb(n - 1 + j, j) * (2 + t_sum) ** -(n + j) for j in range(n))
        assert float(theory.so_pfa(n * t_sum, n, n)) == pytest.approx(method, rel=1e-10)
        assert float(theory.go_pfa(n * t_sum, n, n)) == pytest.approx(2 * (1 + t_sum) ** -n - method, rel=1e-10)


def _go_pfa_exact(factor: Fraction, n1: int, n2: int) -> Fraction:
    """GO-CFAR's Pfa, E[exp(-factor max(U, V))] for U, V the means of n1 and n2 unit
    exponentials, in exact rational arithmetic: each half's term E[exp(-f U) 1{U > V}] is
    E[exp(-f U)] less E[exp(-f U) P(V <= U | U)], with P(V <= u) = 1 - sum_{j<n2} exp(-n2 u)
    (n2 u)^j / j! and the Gamma moments E[exp(-s U) U^j] = n1^n1 (n1 + j - 1)! / ((n1 - 1)!
    (n1 + s)^(n1 + j)). The difference that cancels in floating point is exact here."""
    def greater(n1, n2):
        def moment(s, j):
            return Fraction(n1) ** n1 * math.factorial(n1 + j - 1) / (math.factorial(n1 - 1) * (n1 + s) ** (n1 + j))
        return moment(factor, 0) - sum(Fraction(n2) ** j / math.factorial(j) * moment(factor + n2, j)
                                       for j in range(n2))
    return greater(n1, n2) + greater(n2, n1)


@pytest.mark.parametrize("n1, n2", [(20, 20), (1, 20), (5, 20), (10, 7)])
def test_go_pfa_against_exact_rational_arithmetic_far_into_the_tail(n1, n2):
    """Within 1e-13 of the exact value from a Pfa of 0.5 to 1e-137 (measured: 2e-14 at most; the
    exponential of a logarithm near -300 costs up to about 300 units in the last place, as
    ``ca_pfa``'s does). The formula before (both
    halves' CA terms less SO's) was 3.7e-8 off at (1, 20) and factor 40 (Pfa 8.6e-11), 5.6 %
    at factor 100 (4.4e-17) and had no correct digit beyond; its factors for design values
    below about 1e-15 came out far too large."""
    for factor in ["1/2", "10", "40", "100", "200", "1000", "100000"]:
        exact = _go_pfa_exact(Fraction(factor), n1, n2)
        value = float(theory.go_pfa(float(Fraction(factor)), n1, n2))
        assert abs(Fraction(value) - exact) <= Fraction(1, 10 ** 13) * exact, (factor, value, float(exact))


@pytest.mark.parametrize("pfa", [1e-12, 1e-20, 1e-40])
def test_go_factors_reach_small_design_pfas(pfa):
    """The factor solved for a design Pfa gives it back, for every window shape of a scan's ends
    (1 to 20 cells in the leading half): before, 1e-20 gave factors up to 1.5e10 (a threshold
    nothing crosses), and 1e-25 no factor at all."""
    for n1 in (1, 2, 5, 20):
        factor = theory.go_factor(pfa, n1, 20)
        exact = _go_pfa_exact(Fraction(factor), n1, 20)
        assert abs(float(exact) / pfa - 1) < 1e-9, (n1, factor, float(exact))
        assert factor < theory.ca_factor(pfa, 20) * 1.5      # GO's threshold on a 20-cell window


@pytest.mark.parametrize("n1, n2", [(7, 12), (12, 3), (1, 9)])
def test_so_and_go_with_unequal_halves_by_monte_carlo(n1, n2):
    rng = np.random.default_rng(n1 * 100 + n2)
    trials = 400_000
    lead = rng.exponential(1.0, (trials, n1)).mean(axis=1)
    lag = rng.exponential(1.0, (trials, n2)).mean(axis=1)
    cut = rng.exponential(1.0, trials)
    for pick, curve in [(np.minimum, theory.so_pfa), (np.maximum, theory.go_pfa)]:
        factor = 3.0
        p = float(curve(factor, n1, n2))
        assert binomial_ok(int((cut > factor * pick(lead, lag)).sum()), trials, p)


# -- windows: the numba kernels against plain references and brute force ---------------------


def brute_force(power, n_train, n_guard, rank_index):
    """Per bin, by loops: the reference cells that exist, their mean and their ordered value."""
    n_az, n_bins = power.shape
    mean, ordered = np.zeros(power.shape), np.zeros(power.shape)
    for k in range(n_bins):
        cells = [j for j in range(k - n_guard - n_train, k - n_guard) if j >= 0]
        cells += [j for j in range(k + n_guard + 1, k + n_guard + n_train + 1) if j < n_bins]
        window = power[:, cells]
        mean[:, k] = window.mean(axis=1)
        ordered[:, k] = np.sort(window, axis=1)[:, rank_index[k]]
    return mean, ordered


@pytest.mark.parametrize("quantised", [False, True])
def test_window_statistics_equal_brute_force_including_edges(quantised):
    rng = np.random.default_rng(3)
    power = rng.exponential(2.0, (30, 70))
    if quantised:                      # ties, as in 8-bit radar data
        power = np.floor(power * 2) / 2
    n_train, n_guard = 8, 2
    leading, lagging = window_sizes(70, n_train, n_guard)
    assert leading[:3].tolist() == [0, 0, 0] and leading[10:].min() == 8 and lagging[-3:].tolist() == [0, 0, 0]
    rank_index = np.clip(np.rint(12 * (leading + lagging) / 16).astype(int), 1, leading + lagging) - 1
    mean, ordered = brute_force(power, n_train, n_guard, rank_index)
    lead_sum, lag_sum = half_window_sums(power, n_train, n_guard)
    np.testing.assert_allclose((lead_sum + lag_sum) / (leading + lagging), mean, rtol=1e-12)
    np.testing.assert_allclose(np.add(*half_window_sums_reference(power, n_train, n_guard)), lead_sum + lag_sum,
                               rtol=1e-12)
    np.testing.assert_array_equal(ordered_statistic(power, n_train, n_guard, rank_index), ordered)
    np.testing.assert_array_equal(ordered_statistic_reference(power, n_train, n_guard, rank_index), ordered)
    # the detectors' thresholds are their factors times these statistics
    for name, statistic in [("ca", mean), ("os", ordered)]:
        d = detector(name, pfa=1e-3, n_train=n_train, n_guard=n_guard, noise_floor=None, rank=12)
        g = d.geometry(70)
        np.testing.assert_allclose(d.detect(power).threshold, g.factor * statistic, rtol=1e-12)


def test_window_sums_keep_small_values_next_to_huge_ones():
    power = np.ones((1, 200))
    power[0, 50] = 1e13               # the largest value an 8-bit, 0.5 dB sensor can report
    lead, lag = half_window_sums(power, 10, 1)
    assert lead[0, 150] == 10.0 and lag[0, 10] == 10.0


# -- false-alarm rates under every noise model, interior and edge bins --------------------------


NOISE = {
    "exponential": ({"type": "exponential"}, lambda m, shape, rng: m.sample(shape, rng, mean_power=3.0)),
    "rayleigh": ({"type": "rayleigh"}, lambda m, shape, rng: m.sample(shape, rng, mean_power=3.0)),
    "weibull": ({"type": "weibull", "shape": 0.7}, lambda m, shape, rng: m.sample(shape, rng, scale=2.0)),
}
BIN_GROUPS = {"first bin": [0], "partial window": [4], "interior": list(range(12, 48)), "last bin": [59]}


@pytest.mark.parametrize("model_name", list(NOISE))
def test_empirical_pfa_of_every_detector_after_whitening(model_name):
    section, draw = NOISE[model_name]
    model = radarmap.create("noise_model", section)
    rng = np.random.default_rng(sum(map(ord, model_name)))
    values = draw(model, (40_000, 60), rng)
    power = model.whiten(values, (np.arange(60) + 0.5) * 0.5)
    pfa = 1e-2
    for name in DETECTORS:
        detections = detector(name, pfa=pfa, n_train=8, n_guard=1, noise_floor=None).detect(power)
        for group, bins in BIN_GROUPS.items():
            count = int(detections.mask[:, bins].sum())
            n = detections.mask.shape[0] * len(bins)
            assert binomial_ok(count, n, pfa), f"{name} on {model_name}, {group}: {count / n:.4g} vs {pfa}"


def test_weibull_without_whitening_misses_the_design_pfa_and_whitening_restores_it():
    rng = np.random.default_rng(21)
    model = radarmap.create("noise_model", {"type": "weibull", "shape": 0.6})
    clutter = model.sample((40_000, 60), rng, scale=1.0)
    ca = detector("ca", pfa=1e-3, n_train=8, n_guard=1, noise_floor=None)
    n = clutter[:, 12:48].size
    raw = int(ca.detect(clutter).mask[:, 12:48].sum())
    whitened = int(ca.detect(model.whiten(clutter, np.arange(60.0))).mask[:, 12:48].sum())
    assert raw / n > 10 * 1e-3            # spiky clutter breaks the exponential factor
    assert binomial_ok(whitened, n, 1e-3)


def test_weibull_shape_fitted_per_scan_is_reported_and_whitens():
    rng = np.random.default_rng(22)
    model = radarmap.create("noise_model", {"type": "weibull", "shape": None, "fit_min_range_m": 5.0})
    true = radarmap.create("noise_model", {"type": "weibull", "shape": 1.6})
    clutter = true.sample((40_000, 60), rng, scale=4.0)
    power = model.whiten(clutter, (np.arange(60) + 0.5) * 0.5)
    fitted = model.report()["shape_fitted_mean"]
    # the ML shape estimate of n Weibull values has standard error 0.78 c / sqrt(n) (20 000 used)
    assert fitted == pytest.approx(1.6, abs=4 * 0.78 * 1.6 / math.sqrt(20_000))
    n = power[:, 12:48].size
    assert binomial_ok(int(detector("os", pfa=1e-2, n_train=8, n_guard=1).detect(power).mask[:, 12:48].sum()), n, 1e-2)


def test_fixed_threshold_pfa_of_each_noise_model():
    rng = np.random.default_rng(23)
    n = 400_000
    for section, draw in NOISE.values():
        model = radarmap.create("noise_model", section)
        values = draw(model, (n,), rng)
        threshold = np.quantile(values, 0.99)
        scale = 2.0 if section["type"] == "weibull" else 3.0
        p = float(model.fixed_pfa(threshold, scale))
        assert binomial_ok(int((values > threshold).sum()), n, p)


# -- detection probability on Swerling I targets ------------------------------------------------


@pytest.mark.parametrize("name", DETECTORS)
def test_empirical_pd_matches_the_detectors_curve(name):
    rng = np.random.default_rng(31)
    n_az, n_bins = 30_000, 100
    snr = np.zeros((n_az, n_bins))
    targets = [30, 70]                   # further apart than the window of 2 x (8 + 1) + 1 bins
    snr[:, targets] = 10 ** (10 / 10)
    power = draw_power(snr, 1.0, 0.0, rng)
    d = detector(name, pfa=1e-3, n_train=8, n_guard=1, noise_floor=None, noise_power=1.0)
    detections = d.detect(power)
    pd = np.asarray(d.pd(snr, detections))[:, targets] if name != "fixed" else np.full((1, 2), d.pd(10.0))
    expected = float(pd.mean())
    assert 0.3 < expected < 0.95
    assert binomial_ok(int(detections.mask[:, targets].sum()), n_az * 2, expected)


# -- the noise estimate: unbiased, with the relative variance the likelihoods use ------------


@pytest.mark.parametrize("name", CFAR)
def test_noise_estimate_is_unbiased_and_its_relative_variance_is_right(name):
    rng = np.random.default_rng(41)
    power = rng.exponential(5.0, (100_000, 40))
    d = detector(name, pfa=1e-3, n_train=8, n_guard=1, noise_floor=None)
    detections = d.detect(power)
    predicted = np.broadcast_to(d.noise_relative_variance(detections), (40,))
    for k in (0, 5, 20):                # an edge bin, a partial window, the interior
        estimate = detections.noise_estimate[:, k] / 5.0
        se = estimate.std() / math.sqrt(estimate.size)
        assert abs(estimate.mean() - 1.0) < 4 * se
        # relative variance: the variance of the squared deviations gives its standard error
        deviation = (estimate - estimate.mean()) ** 2
        tolerance = 4 * deviation.std() / math.sqrt(deviation.size)
        assert abs(deviation.mean() - predicted[k]) < tolerance, f"{name} bin {k}"


# -- real-data behaviour: clipped runs and the noise floor -------------------------------------


def test_noise_floor_stops_clipped_runs_from_detecting_everything():
    rng = np.random.default_rng(51)
    power = rng.exponential(1.0, (2000, 200))
    power[power < 0.7] = 0.0          # a sensor that clips its noise floor: half the bins are 0
    power[:, 80:120] = np.where(rng.random((2000, 40)) < 0.9, 0.0, 0.01)   # long clipped runs
    unfloored = detector("os", pfa=1e-4, n_train=8, n_guard=1, noise_floor=None).detect(power)
    floored_detector = detector("os", pfa=1e-4, n_train=8, n_guard=1)
    floored = floored_detector.detect(power)
    run = slice(90, 110)
    # without a floor the OS estimate is 0 in a clipped run and almost every non-zero bin is detected
    nonzero = int((power[:, run] > 0).sum())
    assert nonzero > 3000 and unfloored.mask[:, run].sum() > 0.95 * nonzero
    assert floored.mask[:, run].sum() == 0
    assert floored.n_floored > 2000 * 20 and floored_detector.report()["bins_floored"] == floored.n_floored


# -- parameters ----------------------------------------------------------------------------------


@pytest.mark.parametrize("section, message", [
    ({"type": "os", "rank": 41}, "detector.rank: must be in [1, 40], got 41"),
    ({"type": "os", "rank": 0, "n_train": 4}, "detector.rank: must be in [1, 8], got 0"),
    ({"type": "ca", "pfa": 1.0}, "detector.pfa: must be in (0, 1), got 1.0"),
    ({"type": "go", "pfa": 0.0}, "detector.pfa: must be in (0, 1), got 0.0"),
    ({"type": "so", "n_train": 0}, "detector.n_train: must be in [1, 10000], got 0"),
    ({"type": "ca", "min_reference": 50}, "detector.min_reference: must be in [1, 40], got 50"),
    ({"type": "ca", "noise_floor": "high"}, "detector.noise_floor: expected a number or 'auto' or null, got 'high'"),
])
def test_bad_parameters_are_config_errors(section, message):
    with pytest.raises(ConfigError) as info:
        radarmap.create("detector", section)
    assert str(info.value) == message


def test_a_window_longer_than_the_scan_is_a_config_error():
    with pytest.raises(ConfigError, match=r"^detector.n_train: the window of 2 x \(n_train \+ n_guard\) \+ 1 = 45 "
                                          r"bins is longer than the scan \(30 bins\)$"):
        detector("ca", n_train=20, n_guard=2).detect(np.ones((2, 30)))


def test_min_reference_leaves_short_windows_untested():
    d = detector("ca", pfa=1e-3, n_train=8, n_guard=1, min_reference=12)
    detections = d.detect(np.random.default_rng(0).exponential(1.0, (10, 60)) + 100.0 * (np.arange(60) < 3))
    assert detections.tested.tolist() == [bool(v) for v in (detections.n_reference >= 12)]
    assert not detections.mask[:, ~detections.tested].any() and (~detections.tested).sum() == 10


def test_custom_threshold_factor_reports_the_pfa_of_every_bin():
    d = detector("ca", n_train=8, n_guard=1, threshold_factor=5.0, noise_floor=None)
    rng = np.random.default_rng(61)
    detections = d.detect(rng.exponential(1.0, (100_000, 40)))
    pfa = np.broadcast_to(detections.pfa, (40,))
    assert pfa[20] == pytest.approx((1 + 5.0 / 16) ** -16) and pfa[0] == pytest.approx((1 + 5.0 / 8) ** -8)
    for k in (0, 20):
        assert binomial_ok(int(detections.mask[:, k].sum()), 100_000, float(pfa[k]))


def test_goodness_of_fit_prefers_the_true_model():
    rng = np.random.default_rng(71)
    models = {name: radarmap.create("noise_model", {"type": name, **({"shape": None} if name == "weibull" else {})})
              for name in NOISE}
    power = rng.exponential(2.0, 50_000)
    fits = {name: m.goodness_of_fit(power if name != "rayleigh" else np.sqrt(power)) for name, m in models.items()}
    # exponential power is Rayleigh envelope: the same KS distance; Weibull fits c close to 1
    assert fits["exponential"]["ks"] == pytest.approx(fits["rayleigh"]["ks"], abs=1e-9)
    assert fits["exponential"]["ks"] < 1.63 / math.sqrt(50_000)      # the 1 % critical value
    assert fits["weibull"]["shape"] == pytest.approx(1.0, abs=4 * 0.78 / math.sqrt(20_000))
    spiky = models["weibull"].sample((50_000,), rng, scale=1.0) ** 3   # Weibull of shape 2/3
    assert models["weibull"].goodness_of_fit(spiky)["ks"] < models["exponential"].goodness_of_fit(spiky)["ks"] / 5


def test_the_so_term_by_horners_rule_equals_the_term_by_term_sum():
    rng = np.random.default_rng(8)
    t = rng.uniform(0.0, 200.0, 3000)
    n1 = rng.integers(1, 33, 3000).astype(float)
    n2 = rng.integers(0, 33, 3000).astype(float)
    fast, slow = theory._log_so_term(t, n1, n2), log_so_term_reference(t, n1, n2)
    assert np.array_equal(np.isneginf(fast), n2 == 0)
    np.testing.assert_allclose(fast[n2 > 0], slow[n2 > 0], rtol=1e-12, atol=1e-12)


# -- the fused kernels against whole-array numpy ------------------------------------------------


@pytest.mark.parametrize("name", ["ca", "os", "go", "so"])
@pytest.mark.parametrize("data", ["float", "8-bit", "8-bit clipped"])
@pytest.mark.parametrize("noise_floor", ["auto", None, 0.8])
def test_detect_equals_whole_array_numpy_bit_for_bit(name, data, noise_floor):
    from reference.cfar import detect_reference

    rng = np.random.default_rng(11)
    power = rng.exponential(1.0, (42, 300))       # rows in fours and two more
    power[:, 100] += 80.0                         # a wall along every azimuth
    if data != "float":
        counts = np.clip(np.rint(10 * np.log10(power) / 0.5) + 40, 0, 255)
        if data == "8-bit clipped":
            counts = np.maximum(counts, 38)      # a clip level: ties at the bottom
        power = 10 ** ((counts - 40) * 0.5 / 10)
    d = detector(name, pfa=1e-3, n_train=12, n_guard=2, noise_floor=noise_floor, min_reference=4)
    result = d.detect(power)
    mask, threshold, noise, n_floored = detect_reference(d, power)
    np.testing.assert_array_equal(result.noise_estimate, noise)
    np.testing.assert_array_equal(result.threshold, threshold)
    np.testing.assert_array_equal(result.mask, mask)
    assert result.n_floored == n_floored


@pytest.mark.parametrize("max_levels", [256, 1024])
def test_histogram_ranking_equals_the_sorted_windows_at_every_rank_and_edge(max_levels):
    from radarmap_plugins.detectors.levels import ordered_statistic_of_levels, quantize

    rng = np.random.default_rng(5)
    for n_bins, n_train, n_guard in [(300, 20, 2), (31, 6, 0), (17, 4, 3)]:
        codes = rng.integers(0, max_levels, (25, n_bins))
        levels_db = np.sort(rng.uniform(-20, 60, max_levels))
        power = 10 ** (levels_db[codes] / 10)
        quantized = quantize(power)
        assert quantized is not None
        codes_found, levels = quantized
        np.testing.assert_array_equal(levels[codes_found], power)
        assert np.all(np.diff(levels) > 0)
        leading, lagging = window_sizes(n_bins, n_train, n_guard)
        n = np.maximum(leading + lagging, 1)
        for fraction in (0.0, 0.3, 0.75, 1.0):
            rank_index = np.clip(np.rint(fraction * n).astype(int), 1, n) - 1
            np.testing.assert_array_equal(
                ordered_statistic_of_levels(codes_found, levels, n_train, n_guard, rank_index),
                ordered_statistic(power, n_train, n_guard, rank_index))


def test_quantize_gives_up_on_floating_point_data_and_keeps_signed_zero_apart():
    from radarmap_plugins.detectors.levels import MAX_LEVELS, quantize

    rng = np.random.default_rng(2)
    assert quantize(rng.exponential(size=(10, 200))) is None
    exactly_enough = rng.permutation(np.repeat(np.arange(MAX_LEVELS, dtype=float), 3)).reshape(3, -1)
    assert quantize(exactly_enough)[1].size == MAX_LEVELS
    assert quantize(exactly_enough, max_levels=MAX_LEVELS - 1) is None
    zeros = np.array([[0.0, -0.0, 1.0, 0.0]])
    codes, levels = quantize(zeros)
    np.testing.assert_array_equal(levels[codes], zeros)
    assert np.array_equal(np.signbit(levels[codes]), np.signbit(zeros))


# -- scans of zeros, overflowed whitening, extreme thresholds ----------------------------------

@pytest.mark.parametrize("kind", ["ca", "os", "go", "so"])
@pytest.mark.parametrize("layout", ["zeros", "a few values between the floor's samples"])
def test_a_scan_of_zeros_gives_no_zero_noise_estimate_and_no_nan_likelihoods(kind, layout):
    """The auto floor's sample of every 97th value all zeros: a noise estimate of 0 made every
    non-zero bin a detection and theta_d 0/0 = NaN (which then made every map cell NaN)."""
    power = np.zeros((4, 200))
    if layout != "zeros":
        power.flat[np.arange(40) * 19 + 1] = 0.5                   # none on the sample's stride of 97
    detector = radarmap.create("detector", {"type": kind, "pfa": 1e-3, "n_train": 8, "n_guard": 2})
    detections = detector.detect(power)
    assert np.all(detections.noise_estimate > 0.0)
    assert detections.mask.sum() < 40
    for curve in ("tabulated", "direct"):
        estimator = radarmap.create("likelihood", {"type": "swerling1", "pd_curve": curve})
        likelihoods = estimator.estimate(power, detections, detector)
        assert np.isfinite(likelihoods.theta_d).all() and np.isfinite(likelihoods.theta_d_std).all()


def test_without_a_floor_a_zero_noise_estimate_gives_an_snr_of_zero_not_nan():
    from radarmap_plugins.likelihoods.swerling1 import snr_estimate

    assert snr_estimate(np.array([0.0, 2.0, 3.0]), np.array([0.0, 0.0, 1.0])).tolist() == [0.0, 0.0, 2.0]


def test_nan_likelihoods_are_refused():
    with pytest.raises(ValueError, match="theta_d must lie in \\[0, 1\\] \\(no NaN\\)"):
        radarmap.Likelihoods(np.array([0.5, np.nan]), np.zeros(2), np.full(2, 1e-3), np.zeros(2), np.ones(2, bool))


def test_the_fixed_detector_estimates_its_noise_over_the_non_zero_bins():
    """Two thirds of a scan clipped to 0: the median of all bins was 0, the estimate the least
    float, and every non-zero bin detected."""
    rng = np.random.default_rng(4)
    power = rng.exponential(1.0, (40, 600))
    power[:, :400] = 0.0
    detections = radarmap.create("detector", {"type": "fixed", "pfa": 1e-6}).detect(power)
    assert float(detections.noise_estimate.flat[0]) == pytest.approx(1.0, rel=0.1)
    assert detections.mask.sum() == 0


def test_a_weibull_fit_without_positive_values_is_a_data_error():
    from radarmap_plugins.noise_models.weibull import fit_shape

    with pytest.raises(radarmap.DataError, match="0 positive values in the fit's range"):
        fit_shape(np.zeros(1000))


def test_a_threshold_factor_just_below_the_limit_is_found():
    """OS, rank 1 of 40, Pfa 1e-10 needs a factor of about 4e11: the bracket stopped at 2.7e11."""
    detector = radarmap.create("detector", {"type": "os", "pfa": 1e-10, "rank": 1, "n_train": 20})
    factor = float(np.max(detector.geometry(200).factor[detector.geometry(200).tested]))
    assert theory.os_log_pfa(factor, 40, 1) == pytest.approx(math.log(1e-10), rel=1e-9)


def test_a_whitening_that_overflows_is_a_clear_error():
    """A Rayleigh envelope of 1e160 squared is inf: the detectors' running sums would turn it to
    NaN over 32 bins; the pipeline names the scan and the bin instead."""
    from radarmap.pipeline import _check_finite

    power = np.ones((3, 50))
    scan = radarmap.Scan(power * 1e160, np.linspace(0, 2 * np.pi, 3, endpoint=False), 0.5, 0, radarmap.Pose2D(),
                         index=7)
    with np.errstate(over="ignore"):
        whitened = radarmap.create("noise_model", {"type": "rayleigh"}).whiten(scan.power, scan.ranges_m)
    with pytest.raises(radarmap.DataError, match=r"scan 7: noise model 'rayleigh' made 150 bins non-finite \(the "
                                                 r"first at azimuth 0, bin 0\)"):
        _check_finite(whitened, scan, radarmap.create("noise_model", {"type": "rayleigh"}))
    _check_finite(np.full((3, 50), 1e300), scan, None)            # large, finite: a sum overflows, the values do not


def test_a_design_pfa_out_of_the_reach_of_a_window_is_a_config_error_that_says_what_to_do():
    """SO-CFAR with one cell in a half window (at a scan's ends) has a Pfa that falls only as
    1 / factor: 1e-20 needs a factor of 1e20. Before, the run failed at its first scan with the
    solver's ValueError as a plugin error; now a config error names the remedy, and the remedy
    works (the bins nearer the ends untested)."""
    power = np.random.default_rng(3).exponential(1.0, (4, 200))
    with pytest.raises(ConfigError, match=r"detector\.pfa: 1e-20 is out of reach of so-CFAR's window of 1 leading "
                                          r"and 20 lagging cells, at the scan's ends .*\(detector\.min_reference: 22\)"):
        radarmap.create("detector", {"type": "so", "pfa": 1e-20}).detect(power)
    detections = radarmap.create("detector", {"type": "so", "pfa": 1e-20, "min_reference": 22}).detect(power)
    # bin 3 has 1 leading cell (2 guard cells between), bin 4 two: 22 reference cells with 20 lagging
    assert detections.tested[4:196].all() and not detections.tested[:4].any() and not detections.tested[196:].any()
    assert np.isfinite(detections.threshold[:, detections.tested]).all()
