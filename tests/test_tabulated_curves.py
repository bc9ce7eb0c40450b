"""Tabulated detection curves (method.md 9) and the one-pass swerling1 estimator on them,
against the detectors' formulas and the estimator's whole-array path."""

from __future__ import annotations

import numba
import numpy as np
import pytest

import radarmap
from radarmap_plugins.detectors.curves import interpolate

CFAR = ["ca", "os", "go", "so"]
# S in [0, 1e6]: dense where the curves bend, then log-spaced
SNR = np.concatenate([np.linspace(0.0, 20.0, 1601), np.geomspace(20.0, 1e6, 801)])


def cfar(name, **params):
    return radarmap.create("detector", {"type": name, "pfa": 1e-6, "n_train": 20, "n_guard": 2, **params})


def bins_at(detections, snr):
    """Every SNR at every bin of the scan (rows: SNR values; columns: the scan's bins)."""
    return np.broadcast_to(snr[:, None], (snr.size, detections.mask.shape[1])).copy()


@pytest.mark.parametrize("name", CFAR)
def test_tabulated_pd_equals_the_formula_at_every_window_of_a_scan(name):
    d = cfar(name)
    detections = d.detect(np.random.default_rng(0).exponential(size=(2, 140)))
    table = d.pd_table(detections)
    assert table.pd.shape[0] == np.unique(np.stack([d.geometry(140).leading, d.geometry(140).lagging,
                                                    d.geometry(140).rank_index]), axis=1).shape[1]
    snr = bins_at(detections, SNR)
    pd, slope = interpolate(table, snr)
    direct_pd, direct_slope = d.pd_slope(snr, detections)
    assert np.max(np.abs(pd - direct_pd)) < 1e-9
    if name in ("ca", "os"):          # their slopes are closed forms
        assert np.max(np.abs(slope - direct_slope)) < 1e-9
    # against a fourth-order central difference of the formula's Pd (GO and SO give their
    # slope by a plain central difference, itself ~1e-8 off)
    h = 1e-3 * (1.0 + snr)
    pd_at = [d.pd(np.maximum(snr + m * h, 0.0), detections) for m in (-2, -1, 1, 2)]
    numeric = (pd_at[0] - 8 * pd_at[1] + 8 * pd_at[2] - pd_at[3]) / (12 * h)
    interior = snr >= 2e-3                                  # where the stencil fits in S >= 0
    assert np.max(np.abs(slope - numeric)[interior]) < 1e-9


def test_untested_bins_have_no_curve():
    d = cfar("os", min_reference=40)
    detections = d.detect(np.random.default_rng(1).exponential(size=(2, 100)))
    snr = bins_at(detections, np.array([0.0, 10.0, 1e9, 1e20]))          # the last: beyond the last knot
    pd, slope = interpolate(d.pd_table(detections), snr)
    untested = ~d.geometry(100).tested
    assert untested.any() and np.all(pd[:, untested] == 0) and np.all(slope[:, untested] == 0)
    assert np.max(np.abs(pd - d.pd(snr, detections))) < 1e-9


def estimate_both(params, power, detector):
    detections = detector.detect(power)
    tabulated = radarmap.create("likelihood", {"type": "swerling1", **params})
    direct = radarmap.create("likelihood", {"type": "swerling1", **params, "pd_curve": "direct"})
    return tabulated.estimate(power, detections, detector), direct.estimate(power, detections, detector), \
        tabulated, direct


MODES = {
    "paper": {},
    "snr_prior learned": {"non_detection": "snr_prior"},
    "snr_prior fixed, no shadow": {"non_detection": "snr_prior", "prior_snr_db": 20.0, "shadow_snr_db": None},
    "uncertain pfa": {"pfa_uncertainty": 0.5},
}


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("name", CFAR)
@pytest.mark.parametrize("data", ["float", "8-bit"])
def test_the_one_pass_estimator_equals_the_whole_array_path(mode, name, data):
    rng = np.random.default_rng(7)
    power = rng.exponential(size=(30, 400))
    power[:, 150] += rng.exponential(300.0, 30)           # a wall: detections, and a shadow behind it
    power[:, 260] += rng.exponential(20.0, 30)             # weaker targets in the shadow
    if data == "8-bit":
        power = 10 ** (np.clip(np.rint(10 * np.log10(power) / 0.5), -40, 215) * 0.05)
    a, b, tabulated, direct = estimate_both(MODES[mode], power, cfar(name, n_train=12, min_reference=6))
    np.testing.assert_array_equal(np.broadcast_to(a.informative, power.shape),
                                  np.broadcast_to(b.informative, power.shape))
    assert np.max(np.abs(a.theta_d - b.theta_d)) < 1e-9
    # the whole-array path's spread is |dPd/dS| (1 + S) sqrt(1 + c): for GO and SO from their
    # plain central difference, ~1e-8 off (the tables' slopes are held to 1e-9 above)
    assert np.max(np.abs(a.theta_d_std - b.theta_d_std)) < (1e-9 if name in ("ca", "os") else 5e-8)
    np.testing.assert_array_equal(a.theta_fa, b.theta_fa)
    np.testing.assert_array_equal(a.theta_fa_std, b.theta_fa_std)
    assert tabulated.report() == direct.report()
    if mode.startswith("snr_prior learned"):
        assert not np.broadcast_to(a.informative, power.shape)[:, 152:].all()   # the shadow is there


def test_a_detector_without_tables_takes_the_whole_array_path():
    fixed = radarmap.create("detector", {"type": "fixed", "pfa": 1e-4})
    assert not isinstance(fixed, radarmap.TabulatesPd) and isinstance(cfar("os"), radarmap.TabulatesPd)
    power = np.random.default_rng(3).exponential(size=(5, 60))
    a, b, *_ = estimate_both({"non_detection": "snr_prior"}, power, fixed)
    np.testing.assert_array_equal(a.theta_d, b.theta_d)


@pytest.mark.parametrize("name", CFAR)
def test_detections_and_likelihoods_are_the_same_for_any_number_of_threads(name):
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one thread only")
    rng = np.random.default_rng(9)
    counts = rng.integers(0, 120, (64, 900))
    results = []
    for power in (rng.exponential(size=(64, 900)), 10 ** (counts * 0.05)):
        for threads in (1, 2):
            previous = numba.get_num_threads()
            numba.set_num_threads(threads)
            try:
                d = cfar(name)
                det = d.detect(power)
                lik = radarmap.create("likelihood", {"type": "swerling1", "non_detection": "snr_prior"}).estimate(
                    power, det, d)
            finally:
                numba.set_num_threads(previous)
            results.append([det.mask, det.threshold, det.noise_estimate, lik.theta_d, lik.theta_d_std,
                            lik.informative])
    for one, two in (results[0:2], results[2:4]):
        for x, y in zip(one, two):
            np.testing.assert_array_equal(x, y)


def test_pd_curve_is_checked():
    with pytest.raises(radarmap.ConfigError, match="pd_curve"):
        radarmap.create("likelihood", {"type": "swerling1", "pd_curve": "spline"})


def test_params_default_to_tabulated():
    assert radarmap.create("likelihood", {"type": "swerling1"}).params.pd_curve == "tabulated"
