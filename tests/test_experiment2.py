"""The paper's claim on the simulated car park (experiment 2), end to end: 198 scans each.

The particle filter runs as examples/experiment2.py's variant "misses at a 30 dB target prior",
the classical map as its constant-likelihood log-odds baseline with OctoMap's clamps; the
README's experiment-2 table lists both.
"""

from __future__ import annotations

import pytest

import radarmap

# one module fixture (two 198-scan runs) serves every test: they share a worker when run in parallel
pytestmark = [pytest.mark.slow, pytest.mark.heavy, pytest.mark.xdist_group("experiment2")]

PARTICLE = ["likelihood.non_detection=snr_prior", "likelihood.prior_snr_db=30", "likelihood.shadow_snr_db=null"]
CLASSICAL = ["likelihood.type=constant", "filter.type=binary_bayes"]


def metrics_of(overrides: list[str], out) -> dict:
    report = radarmap.run("experiment2", overrides=[*overrides, "output.exporters=[npz]"], out=out)
    assert report.record["scans"]["processed"] == 198
    return report.record["metrics"]


@pytest.fixture(scope="module")
def car_park(tmp_path_factory):
    return (metrics_of(PARTICLE, tmp_path_factory.mktemp("particle")),
            metrics_of(CLASSICAL, tmp_path_factory.mktemp("classical")))


def test_the_particle_filter_ranks_occupied_cells_better_than_the_classical_map(car_park):
    particle, classical = car_park
    assert particle["roc_auc"] > classical["roc_auc"]
    assert particle["average_precision"] > classical["average_precision"]


def test_the_particle_filter_recalls_more_occupied_cells_at_most_tripling_false_positives(car_park):
    particle, classical = car_park
    assert particle["recall_at_065"] > classical["recall_at_065"]
    assert particle["false_positive_rate_at_065"] <= 3.0 * classical["false_positive_rate_at_065"]


def test_the_particle_filters_standard_deviation_is_larger_where_its_error_is(car_park):
    particle, _ = car_park
    assert particle["std_error_spearman"] > 0.0
