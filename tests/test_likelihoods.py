"""Measurement likelihood estimators: swerling1 (method.md 4) and the constant inverse model."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.special import logit

import radarmap
from radarmap import BuildContext, ConfigError, Detections, GridSpec, Pose2D
from radarmap.projection import project_to_grid
from radarmap_plugins.likelihoods.constant import inverse_model_likelihoods
from radarmap_plugins.likelihoods.swerling1 import shadow, snr_estimate, snr_std
from radarmap_plugins.sources.radar_model import draw_power

from helpers import make_scan


def os_detector(**params):
    return radarmap.create("detector", {"type": "os", "pfa": 1e-4, "n_train": 8, "n_guard": 1, "noise_floor": None,
                                        **params})


@pytest.mark.parametrize("name", ["fixed", "ca", "os", "go", "so"])
def test_pd_slopes_match_a_numerical_derivative(name):
    params = {"type": name, "pfa": 1e-4} if name == "fixed" else {"type": name, "pfa": 1e-4, "n_train": 8, "n_guard": 1}
    detector = radarmap.create("detector", params)
    detections = detector.detect(np.random.default_rng(0).exponential(1.0, (3, 40)))
    snr = np.linspace(0.0, 200.0, 40)[None, :].repeat(3, axis=0)
    pd, slope = detector.pd_slope(snr, detections)
    step = 1e-4 * (1 + snr)
    numeric = (detector.pd(snr + step, detections) - detector.pd(snr - step, detections)) / (2 * step)
    np.testing.assert_allclose(pd, detector.pd(snr, detections), rtol=1e-12)
    np.testing.assert_allclose(slope, numeric, rtol=1e-4, atol=1e-9)


def test_swerling1_theta_d_is_the_detectors_curve_at_the_snr_estimate():
    rng = np.random.default_rng(1)
    detector = os_detector()
    snr_true = np.zeros((2000, 60))
    snr_true[:, 30] = 20.0
    power = draw_power(snr_true, 1.0, 0.0, rng)
    detections = detector.detect(power)
    s_hat = np.maximum(power / detections.noise_estimate - 1.0, 0.0)
    pd, slope = detector.pd_slope(s_hat, detections)
    relative = detector.noise_relative_variance(detections)
    # the formula at every bin, and the tabulated curves (method.md 9) within 1e-9 of it
    for pd_curve, tolerance in (("direct", {"rtol": 1e-12}), ("tabulated", {"rtol": 0, "atol": 1e-9})):
        lik = radarmap.create("likelihood", {"type": "swerling1", "pd_curve": pd_curve}).estimate(
            power, detections, detector)
        np.testing.assert_allclose(lik.theta_d, detector.pd(s_hat, detections), **tolerance)
        np.testing.assert_allclose(lik.theta_d_std, np.abs(slope) * (1 + s_hat) * np.sqrt(1 + relative), **tolerance)
    assert float(np.max(lik.theta_fa)) == 1e-4 and float(np.max(lik.theta_fa_std)) == 0.0
    # noise bins: S_hat ~ 0, so theta_d ~ theta_fa and a miss carries almost no evidence
    noise = ~detections.mask & (snr_true == 0)
    assert np.median(lik.theta_d[noise]) < 2e-4
    # the target bin's SNR estimate: E[s / mu_hat] ~ (1 + S)(1 + c_mu) to first order (Jensen)
    estimate = power[:, 30] / detections.noise_estimate[:, 30] - 1.0
    expected = 21.0 * (1.0 + relative[30]) - 1.0
    assert abs(estimate.mean() - expected) < 4 * estimate.std() / math.sqrt(estimate.size)


def test_snr_estimate_and_its_spread():
    assert snr_estimate(np.array([3.0, 0.5]), np.array([1.0, 1.0])).tolist() == [2.0, 0.0]
    assert snr_std(np.array([9.0]), 0.25)[0] == pytest.approx(10 * math.sqrt(1.25))


def test_snr_prior_mode_and_its_shadow():
    rng = np.random.default_rng(2)
    power = rng.exponential(1.0, (4, 60))
    power[0, 20] = 1e4                         # a strong target on azimuth 0
    detector = os_detector()
    detections = detector.detect(power)
    paper = radarmap.create("likelihood", "swerling1").estimate(power, detections, detector)
    prior = radarmap.create("likelihood", {"type": "swerling1", "non_detection": "snr_prior", "prior_snr_db": 13.0})
    lik = prior.estimate(power, detections, detector)
    missed = ~detections.mask & np.broadcast_to(detections.tested, power.shape)
    expected = detector.pd(np.full(power.shape, 10 ** 1.3), detections)
    np.testing.assert_allclose(lik.theta_d[missed & lik.informative], expected[missed & lik.informative])
    np.testing.assert_allclose(lik.theta_d[detections.mask], paper.theta_d[detections.mask])
    behind = shadow(detections.mask, snr_estimate(power, detections.noise_estimate), 10 ** 1.5)
    assert behind[0, 21:].all() and not behind[0, :21].any() and not behind[1:].any()
    assert not lik.informative[0, 21:][~detections.mask[0, 21:]].any()
    learned = radarmap.create("likelihood", {"type": "swerling1", "non_detection": "snr_prior"})
    learned.estimate(power, detections, detector)
    detected_snr = snr_estimate(power, detections.noise_estimate)[detections.mask]
    assert learned.report()["prior_snr_db_mean"] == pytest.approx(10 * math.log10(np.median(detected_snr)))


def test_a_fixed_prior_is_the_formulas_on_every_scan_and_computed_once_per_scan_length(monkeypatch):
    import radarmap_plugins.likelihoods.swerling1 as swerling1
    calls = []
    formula = swerling1.pd_and_slope
    monkeypatch.setattr(swerling1, "pd_and_slope", lambda *args: calls.append(1) or formula(*args))
    rng = np.random.default_rng(4)
    detector = radarmap.create("detector", {"type": "so", "pfa": 1e-3, "n_train": 8, "n_guard": 1})
    keys = {"type": "swerling1", "non_detection": "snr_prior", "prior_snr_db": 10.0, "shadow_snr_db": None}
    kept = radarmap.create("likelihood", keys)
    for n_bins, expected_calls in ((60, 1), (60, 1), (60, 1), (75, 2), (60, 2)):
        power = rng.exponential(1.0, (4, n_bins))
        power[:, 30] *= 200.0
        detections = detector.detect(power)
        lik = kept.estimate(power, detections, detector)
        assert len(calls) == expected_calls
        # a fresh estimator evaluates the formula on this scan: the same likelihoods, bit for bit
        fresh = radarmap.create("likelihood", keys).estimate(power, detections, detector)
        calls.pop()
        for field in dataclasses.fields(lik):
            np.testing.assert_array_equal(getattr(lik, field.name), getattr(fresh, field.name))
        missed = ~detections.mask & np.broadcast_to(detections.tested, power.shape)
        np.testing.assert_array_equal(lik.theta_d[missed],
                                      np.clip(detector.pd(np.full(power.shape, 10.0), detections), 0, 1)[missed])
    # another detector (other curves) is not served the first one's prior
    other = radarmap.create("detector", {"type": "so", "pfa": 1e-5, "n_train": 8, "n_guard": 1})
    detections = other.detect(power)
    lik = kept.estimate(power, detections, other)
    missed = ~detections.mask & np.broadcast_to(detections.tested, power.shape)
    np.testing.assert_array_equal(lik.theta_d[missed], other.pd(np.full(power.shape, 10.0), detections)[missed])
    # a learned prior (it changes from scan to scan) and the direct formula compute it on every scan
    for changed in ({"prior_snr_db": None}, {"pd_curve": "direct"}):
        estimator = radarmap.create("likelihood", {**keys, **changed})
        calls.clear()
        for _ in range(3):
            estimator.estimate(power, detections, other)
        assert len(calls) == (3 if "prior_snr_db" in changed else 6)    # direct: the prior and the bins


def test_uncertain_and_adapted_false_alarm_probability():
    detector = os_detector()
    power = np.random.default_rng(3).exponential(1.0, (4, 60))
    detections = detector.detect(power)
    estimator = radarmap.create("likelihood", {"type": "swerling1", "pfa_uncertainty": 0.5, "adapt_pfa": True})
    lik = estimator.estimate(power, detections, detector)
    assert float(np.max(lik.theta_fa)) == pytest.approx(1e-4) and float(np.max(lik.theta_fa_std)) == pytest.approx(5e-5)
    # three cells of 100, 50 and 40 bins (the rest of the scan in none); the third is believed
    # occupied; the first holds three detected bins, the second none, the third two
    of_bin = np.full(power.shape, -1, dtype=np.int32)
    of_bin.flat[:100], of_bin.flat[100:150], of_bin.flat[150:190] = 0, 1, 2
    mask = np.zeros(power.shape, dtype=bool)
    mask.flat[[5, 6, 90, 160, 170]] = True
    measured = radarmap.CellMeasurements(np.arange(3), np.array([True, False, True]), np.zeros(3), np.zeros(3),
                                         np.zeros(3), np.zeros(3), np.array([100, 50, 40]), of_bin=of_bin)
    estimator.estimate(power, dataclasses.replace(detections, mask=mask), detector)
    estimator.feedback(measured, np.array([0.1, 0.15, 0.9]))
    assert estimator.report()["false_alarms_counted"] == 3 and estimator.report()["bins_counted"] == 150
    # Beta prior of mean 1e-4 and std 5e-5, plus 3 false alarms in 150 bins
    common = 1e-4 * (1 - 1e-4) / 5e-5**2 - 1
    a, b = 1e-4 * common + 3, (1 - 1e-4) * common + 147
    adapted = estimator.estimate(power, detections, detector)
    assert float(np.max(adapted.theta_fa)) == pytest.approx(a / (a + b), rel=1e-9)
    assert float(np.max(adapted.theta_fa_std)) == pytest.approx(math.sqrt(a * b / ((a + b) ** 2 * (a + b + 1))))
    with pytest.raises(ConfigError, match="likelihood.adapt_pfa: needs pfa_uncertainty"):
        radarmap.create("likelihood", {"type": "swerling1", "adapt_pfa": True})


def test_each_contexts_false_alarm_rate_converges_to_the_rate_simulated_for_it():
    """Ghosts in the shadow behind a strong return at 1 %, clutter near the sensor at 5 %, the clear
    at 0.1 %; every cell believed empty: each context's theta_fa is its Beta-binomial posterior."""
    import dataclasses

    from radarmap_plugins.likelihoods.contexts import CLEAR, NEAR, SHADOW

    rng = np.random.default_rng(8)
    n_az, n_bins, target, near = 32, 400, 200, 40
    rates = {CLEAR: 1e-3, SHADOW: 1e-2, NEAR: 5e-2}
    detector = os_detector(pfa=1e-3)
    estimator = radarmap.create("likelihood", {"type": "swerling1", "pfa_uncertainty": 0.5, "adapt_pfa": True,
                                               "pfa_contexts": True, "near_bins": near, "context_snr_db": 15.0})
    context = np.full((n_az, n_bins), CLEAR)
    context[:, target + 1:] = SHADOW
    context[:, :near] = NEAR
    rate = np.vectorize(rates.get)(context)
    of_bin = np.arange(n_az * n_bins, dtype=np.int32).reshape(n_az, n_bins)
    n_scans, counts = 60, {c: [0, 0] for c in rates}
    for _ in range(n_scans):
        power = rng.exponential(1.0, (n_az, n_bins))
        power[:, target] = 1e5                                     # a strong reflector on every azimuth
        detections = detector.detect(power)
        mask = rng.random((n_az, n_bins)) < rate
        mask[:, target] = True
        detections = dataclasses.replace(detections, mask=mask)
        estimator.estimate(power, detections, detector)
        measured = radarmap.CellMeasurements(of_bin.ravel(), mask.ravel(), *np.zeros((4, of_bin.size)),
                                             np.ones(of_bin.size, int), of_bin=of_bin)
        prior = np.full(of_bin.size, 0.05)
        prior[of_bin[:, target]] = 0.9                             # the reflector's cells: believed occupied
        estimator.feedback(measured, prior)
        counted = prior[of_bin] < 0.2
        for c in rates:
            counts[c][0] += int(np.count_nonzero(mask & counted & (context == c)))
            counts[c][1] += int(np.count_nonzero(counted & (context == c)))
    report = estimator.report()["contexts"]
    lik = estimator.estimate(power, detections, detector)
    common = 1e-3 * (1 - 1e-3) / 5e-4**2 - 1
    for c, name in ((CLEAR, "clear"), (SHADOW, "shadow"), (NEAR, "near")):
        false_alarms, trials = counts[c]
        assert report[name]["false_alarms_counted"] == false_alarms and report[name]["bins_counted"] == trials
        posterior = (1e-3 * common + false_alarms) / (common + trials)
        theta_fa = lik.theta_fa[context == c]
        np.testing.assert_allclose(theta_fa, posterior, rtol=1e-12)
        # the rate simulated, within four binomial standard errors and the prior's pull
        pull = abs(1e-3 * common - rates[c] * common) / (common + trials)
        assert abs(posterior - rates[c]) < 4 * math.sqrt(rates[c] * (1 - rates[c]) / trials) + pull, name
    with pytest.raises(ConfigError, match="pfa_contexts: needs adapt_pfa"):
        radarmap.create("likelihood", {"type": "swerling1", "pfa_uncertainty": 0.5, "pfa_contexts": True})
    with pytest.raises(ConfigError, match="shadow_snr_db: null"):
        radarmap.create("likelihood", {"type": "swerling1", "pfa_uncertainty": 0.5, "adapt_pfa": True,
                                       "pfa_contexts": True, "non_detection": "snr_prior"})


def test_constant_inverse_model_gives_octomaps_increments_per_cell():
    theta_d, theta_fa = inverse_model_likelihoods(0.7, 0.4)
    assert (theta_d, theta_fa) == (pytest.approx(7 / 15), pytest.approx(0.2))
    assert math.log(theta_d / theta_fa) == pytest.approx(logit(0.7))
    assert math.log((1 - theta_d) / (1 - theta_fa)) == pytest.approx(logit(0.4))
    # through the projection a cell of many bins still gets exactly one hit or one miss
    estimator = radarmap.create("likelihood", "constant")
    mask = np.zeros((90, 400), bool)
    mask[0, 5] = True
    zeros = np.zeros(mask.shape)
    detections = Detections(mask, zeros, zeros + 1, np.zeros(1, int), np.ones(1, bool), 1e-4)
    lik = estimator.estimate(zeros, detections, None)
    m = project_to_grid(make_scan(np.ones(mask.shape), resolution_m=0.05, pose=Pose2D(0.1, 0.1, 0.0)), detections,
                        lik, GridSpec(resolution_m=1.0, size_m=(60.0, 60.0)))
    assert m.n_bins.max() > 50
    np.testing.assert_allclose(m.theta_d, 7 / 15)
    np.testing.assert_allclose(m.theta_fa, 0.2)
    bayes = radarmap.create("filter", {"type": "binary_bayes", "clamp_min": None, "clamp_max": None},
                            context=BuildContext(GridSpec(resolution_m=1.0, size_m=(60.0, 60.0)), np.random.default_rng(0)))
    bayes.update(m)
    np.testing.assert_allclose(np.unique(bayes.cells.log_odds[m.cells]), sorted([logit(0.4), logit(0.7)]))


@pytest.mark.parametrize("n_az", [1, 2, 40])
def test_the_compiled_context_and_peak_passes_equal_numpys(n_az):
    from reference.likelihoods import context_of_bins_reference, non_peaks_reference

    from radarmap_plugins.likelihoods.contexts import context_of_bins
    from radarmap_plugins.likelihoods.peaks import non_peaks

    rng = np.random.default_rng(n_az)
    power = np.round(rng.exponential(3.0, (n_az, 300)), 1)        # equal neighbours
    power[:, 100:110] *= 100.0
    power[::3, 7] = np.nan
    mask = rng.random(power.shape) < 0.2
    mask[:, 100:110] = True
    for noise in (np.full(power.shape, 1.5), 2.0, rng.uniform(0.5, 2.0, power.shape)):
        for near_bins, strong_snr in ((20, 30.0), (0, 5.0), (400, 1.0)):
            np.testing.assert_array_equal(context_of_bins(power, noise, mask, near_bins, strong_snr),
                                          context_of_bins_reference(power, noise, mask, near_bins, strong_snr))
    for range_bins, azimuths in ((2, 1), (0, 0), (1, 3)):
        np.testing.assert_array_equal(non_peaks(power, mask, range_bins, azimuths),
                                      non_peaks_reference(power, mask, range_bins, azimuths))


@pytest.mark.parametrize("n_az", [1, 40])
def test_the_compiled_count_of_false_alarms_by_context_equals_numpys(n_az):
    from reference.likelihoods import count_false_alarms_reference

    from radarmap_plugins.likelihoods.contexts import count_false_alarms

    rng = np.random.default_rng(n_az)
    shape = (n_az, 300)
    of_bin = rng.integers(-1, 500, shape).astype(np.int32)
    prior_mean = rng.uniform(0.0, 1.0, 500)
    prior_mean[::7] = np.nan
    mask, codes = rng.random(shape) < 0.3, rng.integers(0, 3, shape).astype(np.int8)
    got = (np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0, 30.0]))
    expected = tuple(v.copy() for v in got)
    for empty_below in (0.2, 0.0, 1.5):
        count_false_alarms(*got, of_bin, prior_mean, mask, codes, empty_below)
        count_false_alarms_reference(*expected, of_bin, prior_mean, mask, codes, empty_below)
        for g, e in zip(got, expected):
            np.testing.assert_array_equal(g, e)
    # at empty_below 1.5 every bin of a measurement with a finite prior counts: the counts grew
    counted_last = np.bincount(codes[(of_bin >= 0) & np.isfinite(prior_mean[np.maximum(of_bin, 0)])], minlength=3)
    assert (got[1] - [10.0, 20.0, 30.0] >= counted_last).all() and counted_last.min() > 0


def test_spread_peaks_keeps_the_strongest_detection_of_each_neighbourhood_by_brute_force():
    from radarmap_plugins.likelihoods.peaks import non_peaks

    rng = np.random.default_rng(9)
    power = np.round(rng.exponential(1.0, (12, 50)), 1)          # ties among neighbours happen
    mask = rng.random(power.shape) < 0.3
    for range_bins, azimuths in ((1, 1), (2, 0), (0, 2)):
        got = non_peaks(power, mask, range_bins, azimuths)
        for a, k in zip(*np.nonzero(mask)):
            beaten = False
            for da in range(-azimuths, azimuths + 1):
                for dk in range(-range_bins, range_bins + 1):
                    b, j = (a + da) % 12, k + dk
                    if (da or dk) and 0 <= j < 50 and mask[b, j]:
                        beaten |= power[b, j] > power[a, k] or (power[b, j] == power[a, k] and b * 50 + j < a * 50 + k)
            assert got[a, k] == beaten
        assert not (got & ~mask).any()
    # in the estimator: the suppressed detections are left out, the peaks and the misses kept
    detector = os_detector()
    power[2:5, 20:23] += [[200.0, 900.0, 300.0]]                   # a return spread over 3 x 3 bins
    detections = detector.detect(power)
    assert non_peaks(power, detections.mask, 1, 1)[2:5, 20:23].sum() == 8
    lik = radarmap.create("likelihood", {"type": "swerling1", "spread": "peaks", "peak_window": [1, 1]}).estimate(
        power, detections, detector)
    plain = radarmap.create("likelihood", {"type": "swerling1"}).estimate(power, detections, detector)
    expected = np.broadcast_to(plain.informative, power.shape) & ~non_peaks(power, detections.mask, 1, 1)
    np.testing.assert_array_equal(np.broadcast_to(lik.informative, power.shape), expected)


def test_an_infinite_snr_estimate_gives_no_nan_spread():
    """A noise estimate so small that power over it overflows (1e300 over 1e-10): the direct
    formula's spread was |slope| (1 + S) = 0 x inf = NaN there, and a learned prior SNR from such
    detections inf dB (NaN spreads on every missed bin), which made the particle filter's cells
    NaN. Now 0 spread at an infinite SNR, a learned prior at most 300 dB, and a NaN or negative
    spread refused by Likelihoods."""
    power = np.full((4, 200), 1e-10)
    power[:, 100] = 1e300
    detector = radarmap.create("detector", {"type": "ca", "pfa": 1e-3, "noise_floor": None})
    detections = detector.detect(power)
    # every detection's SNR overflows: a noise estimate of 1e-300 everywhere
    detections = dataclasses.replace(detections, noise_estimate=np.full(power.shape, 1e-300))
    assert detections.mask[:, 100].all()
    for mode in ({}, {"non_detection": "snr_prior"}):
        estimator = radarmap.create("likelihood", {"type": "swerling1", "pd_curve": "direct", **mode})
        likelihoods = estimator.estimate(power, detections, detector)
        assert np.isfinite(likelihoods.theta_d_std).all() and (likelihoods.theta_d_std >= 0).all()
    assert np.isfinite(estimator.prior_snr_used).all() and max(estimator.prior_snr_used) <= 300.0
    with pytest.raises(ValueError, match="theta_d_std must be finite and >= 0"):
        dataclasses.replace(likelihoods, theta_d_std=np.full(power.shape, np.nan))


def test_a_zero_noise_estimate_puts_no_detection_in_the_strong_returns_shadow():
    """pfa_contexts' shadow follows the estimator's rule: an SNR of 0 where the noise estimate is
    0 (clipped data without a noise floor), where power / 0 made every detection strong."""
    from radarmap_plugins.likelihoods.context_kernels import context_codes

    power = np.zeros((2, 50))
    power[:, 10] = 5.0
    noise = np.zeros((2, 50))
    mask = power > 0
    codes = context_codes(power, noise, mask, 2, 10.0)
    assert (codes[:, 3:] == codes[0, 3]).all()             # no shadow begins after bin 10
