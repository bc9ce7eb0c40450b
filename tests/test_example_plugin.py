"""The example third-party plugin, examples/radarmap-example-plugin: installed with pip into a
fresh virtual environment and used from the command line; its censored-mean CFAR against
simulation and a brute-force reference; and the README's "Writing a plugin" section, which is
that example."""

from __future__ import annotations

import importlib
import inspect
import json
import re
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import radarmap
from radarmap import ConfigError, ParameterError, hookspecs

from venvs import RUN_TIMEOUT_S, completed

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "radarmap-example-plugin"
DISTRIBUTION, VERSION = "radarmap-example-plugin", "0.1.0"


@pytest.fixture(scope="module")
def plugin():
    """The example's package, imported from the examples folder."""
    sys.path.insert(0, str(EXAMPLE))
    try:
        return importlib.import_module("radarmap_example_plugin")
    finally:
        sys.path.remove(str(EXAMPLE))


def build(plugin, **params):
    """The plugin's detector, built through the hook path the way a config section is."""
    host = radarmap.PluginHost(load_entrypoints=False, plugins=[plugin])
    return radarmap.create("detector", {"type": "censored_mean", **params}, host=host)


def binomial_bounds(trials: int, p: float, sigmas: float = 4.0) -> tuple[float, float]:
    spread = sigmas * np.sqrt(trials * p * (1.0 - p))
    return trials * p - spread, trials * p + spread


# -- the detector against independent truth --------------------------------------------------


@pytest.mark.parametrize("n_train, n_guard, n_censored, pfa", [
    (8, 1, 3, 1e-3),
    (16, 2, 0, 1e-3),       # no censoring: CA-CFAR
    (6, 0, 11, 1e-2),       # all but the smallest censored: OS-CFAR of rank 1
    (10, 2, 5, 1e-4),
])
def test_design_pfa_on_exponential_noise(plugin, n_train, n_guard, n_censored, pfa):
    detector = build(plugin, pfa=pfa, n_train=n_train, n_guard=n_guard, n_censored=n_censored)
    rng = np.random.default_rng(n_train * 100 + n_censored)
    half = n_train + n_guard
    n_azimuths = int(np.ceil(300.0 / (pfa * (200 - 2 * half))))      # about 300 false alarms expected
    power = rng.exponential(7.3, size=(n_azimuths, 200))              # CFAR: any noise power
    detections = detector.detect(power)
    assert detections.tested.tolist() == [half <= b < 200 - half for b in range(200)]
    assert not detections.mask[:, ~detections.tested].any()
    trials = n_azimuths * int(detections.tested.sum())
    low, high = binomial_bounds(trials, pfa)
    assert low < np.count_nonzero(detections.mask) < high


def test_factor_against_the_closed_forms(plugin):
    n = 20
    # nothing censored is CA-CFAR, alpha = n (Pfa^(-1/n) - 1); one kept is OS of rank 1, Pfa = n / (n + alpha)
    assert build(plugin, pfa=1e-3, n_train=10, n_censored=0).factor == pytest.approx(n * (1e-3 ** (-1 / n) - 1),
                                                                                       rel=1e-10)
    assert build(plugin, pfa=1e-3, n_train=10, n_censored=n - 1).factor == pytest.approx(n * (1e3 - 1), rel=1e-10)


def test_false_alarm_formula_by_simulation_of_sorted_windows(plugin):
    """The product formula against windows of exponentials sorted and censored directly."""
    theory = plugin.censored_mean
    rng = np.random.default_rng(3)
    n, k, alpha, trials = 12, 8, 4.0, 400_000
    kept_mean = np.sort(rng.exponential(size=(trials, n)), axis=1)[:, :k].mean(axis=1)
    exceed = np.count_nonzero(rng.exponential(size=trials) > alpha * kept_mean)
    expected = float(theory.false_alarm_probability(alpha, theory.censored_mean_weights(n, k)))
    low, high = binomial_bounds(trials, expected)
    assert 0.01 < expected < 0.2 and low < exceed < high


def test_threshold_equals_a_sorted_window_reference(plugin):
    detector = build(plugin, pfa=1e-4, n_train=6, n_guard=2, n_censored=3)
    rng = np.random.default_rng(5)
    power = np.round(rng.exponential(2.0, size=(4, 60)), 1)      # rounded: ties among the cells
    detections = detector.detect(power)
    n_train, n_guard, half = 6, 2, 8
    k = 2 * n_train - 3
    # E[mean of the k smallest of n unit exponentials], from E[x_(j)] = sum_{i<j} 1 / (n - i)
    unbiasing = np.mean([sum(1.0 / (2 * n_train - i) for i in range(j)) for j in range(1, k + 1)])
    for b in (half, 17, 30, 60 - half - 1):
        for a in range(4):
            reference = np.r_[power[a, b - n_guard - n_train:b - n_guard], power[a, b + n_guard + 1:b + n_guard + 1 + n_train]]
            level = np.sort(reference)[:k].mean()
            assert detections.threshold[a, b] == pytest.approx(detector.factor * level, rel=1e-12)
            assert detections.noise_estimate[a, b] == pytest.approx(level / unbiasing, rel=1e-12)
            assert detections.mask[a, b] == (power[a, b] > detector.factor * level)
    assert np.isinf(detections.threshold[:, :half]).all() and np.isinf(detections.threshold[:, -half:]).all()
    assert (detections.n_reference[detections.tested] == 12).all() and (detections.n_reference[~detections.tested] == 0).all()


def test_noise_estimate_is_unbiased_with_the_stated_relative_variance(plugin):
    detector = build(plugin, pfa=1e-3, n_train=8, n_guard=1, n_censored=4)
    power = np.random.default_rng(7).exponential(2.5, size=(3000, 120))
    detections = detector.detect(power)
    estimate = detections.noise_estimate[:, detections.tested] / 2.5
    assert estimate.mean() == pytest.approx(1.0, abs=0.01)
    assert estimate.var() == pytest.approx(detector.noise_relative_variance(detections), rel=0.05)


def test_pd_of_swerling1_targets(plugin):
    detector = build(plugin, pfa=1e-3, n_train=8, n_guard=1, n_censored=2)
    rng = np.random.default_rng(11)
    n_azimuths, n_bins, snr = 4000, 200, 10.0 ** (13.0 / 10.0)
    power = rng.exponential(1.0, size=(n_azimuths, n_bins))
    targets = np.arange(9, n_bins - 9, 20)        # 20 apart: none in another's window
    power[:, targets] = rng.exponential(1.0 + snr, size=(n_azimuths, targets.size))
    detections = detector.detect(power)
    expected = float(detector.pd(snr))
    low, high = binomial_bounds(power[:, targets].size, expected)
    assert 0.3 < expected < 0.9 and low < np.count_nonzero(detections.mask[:, targets]) < high
    assert float(detector.pd(0.0)) == pytest.approx(1e-3, rel=1e-9)
    per_bin = detector.pd(np.full(power.shape, snr), detections)
    assert (per_bin[:, ~detections.tested] == 0).all() and np.allclose(per_bin[:, detections.tested], expected)


@pytest.mark.parametrize("params, field, message", [
    ({"n_train": 8, "n_censored": 16}, "n_censored", "must be in [0, 15], got 16"),
    ({"n_censored": -1}, "n_censored", "must be in [0, 39], got -1"),
    ({"pfa": 0.0}, "pfa", "must be in (0, 1), got 0.0"),
    ({"pfa": 1.5}, "pfa", "must be in (0, 1), got 1.5"),
    ({"n_train": 0}, "n_train", "must be in [1, 10000], got 0"),
    ({"n_guard": -2}, "n_guard", "must be in [0, 10000], got -2"),
])
def test_bad_parameters_are_parameter_errors(plugin, params, field, message):
    with pytest.raises(ParameterError) as info:
        plugin.CensoredMeanCFAR.Params(**params)
    assert (info.value.field, info.value.message) == (field, message)
    with pytest.raises(ConfigError, match=re.escape(f"detector.{field}: {message}")):
        build(plugin, **params)


def test_a_scan_shorter_than_the_window_is_a_config_error(plugin):
    with pytest.raises(ConfigError, match=r"detector.n_train: a window of 45 bins does not fit in 44"):
        build(plugin).detect(np.ones((2, 44)))


# -- the README's "Writing a plugin" section is this example ----------------------------------


def writing_a_plugin_section() -> str:
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    start = readme.index("\n## Writing a plugin\n")
    end = readme.find("\n## ", start + 1)
    return readme[start:end if end >= 0 else None]


def code_blocks(markdown: str) -> list[tuple[str, str]]:
    return re.findall(r"^```(\w*)\n(.*?)^```$", markdown, re.M | re.S)


def test_every_hookspec_is_named_in_the_writing_a_plugin_section():
    specs = [name for name, function in inspect.getmembers(hookspecs, inspect.isfunction)
             if getattr(function, f"{radarmap.PROJECT_NAME}_spec", None) is not None]
    assert len(specs) >= 9
    section = writing_a_plugin_section()
    assert [name for name in specs if f"`{name}(" not in section] == []


def test_the_sections_code_is_the_examples_code():
    files = {path: path.read_text(encoding="utf-8") for path in sorted(EXAMPLE.rglob("*"))
             if path.is_file() and path.suffix in (".py", ".toml", ".yaml", ".md") and "__pycache__" not in path.parts}
    blocks = code_blocks(writing_a_plugin_section())
    assert {lang for lang, _ in blocks} >= {"toml", "python", "yaml", "sh"}
    for lang, code in blocks:
        assert any(code in text for text in files.values()), f"this {lang} block is not in the example:\n{code}"
    shown = {code for _, code in blocks}
    package = EXAMPLE / "radarmap_example_plugin"
    for module in ("__init__.py", "censored_mean.py"):
        assert files[package / module] in shown, f"the section does not show {module} whole"
    assert files[EXAMPLE / "carpark.yaml"] in shown
    entry_points = tomllib.loads(files[EXAMPLE / "pyproject.toml"])["project"]["entry-points"]["radarmap"]
    lines = "[project.entry-points.radarmap]\n" + "".join(f'{k} = "{v}"\n' for k, v in entry_points.items())
    assert any(lines in code for lang, code in blocks if lang == "toml")


# -- installed with pip into a fresh virtual environment (tests/venvs.py) ---------------------


@pytest.fixture(scope="module")
def installed(fresh_install):
    return fresh_install


@pytest.mark.slow
def test_radarmap_plugins_lists_the_example_with_its_version(installed):
    tmp, bin_dir, env = installed
    listing = completed([str(bin_dir / "radarmap"), "plugins"], env=env, cwd=tmp, timeout=RUN_TIMEOUT_S).stdout
    assert re.search(rf"^detector +censored_mean +censored_mean +{DISTRIBUTION} {re.escape(VERSION)}$", listing, re.M), listing
    assert re.search(r"^detector +os +radarmap_plugins\.detectors +radarmap ", listing, re.M), listing


@pytest.mark.slow
def test_radarmap_run_selects_the_example_from_yaml(installed):
    tmp, bin_dir, env = installed
    yaml_block = next(code for lang, code in code_blocks(writing_a_plugin_section()) if lang == "yaml")
    config = tmp / "censored_mean.yaml"
    config.write_text(yaml_block, encoding="utf-8")
    out = tmp / "out"
    completed([str(bin_dir / "radarmap"), "run", str(config), "--set", "source.n_scans=3", "--out", str(out)],
              env=env, cwd=tmp, timeout=RUN_TIMEOUT_S)
    record = json.loads((out / "run.json").read_text(encoding="utf-8"))
    detector = next(c for c in record["components"] if c["slot"] == "detector")
    assert detector == {"slot": "detector", "name": "censored_mean",
                        "class": "radarmap_example_plugin.censored_mean.CensoredMeanCFAR",
                        "plugin": "censored_mean", "distribution": DISTRIBUTION, "version": VERSION}
    assert record["config"]["detector"]["type"] == "censored_mean"
    assert record["scans"]["processed"] == 3 and record["detections"] > 0
