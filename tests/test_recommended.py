"""configs/recommended.yaml: what the README claims for it on the car park, and that it maps
the real scans as it comes.

The car-park runs (the recommended pipeline with the car park as its source, on experiment 2's
grid) take minutes, 325 s for the four here, most of it the particle filter's (it draws every
cell's uncertain theta_fa from its Beta, per particle): they are `heavy`. The margins asserted
are the measured figures', stated beside each assertion; the issue 14 target that the
configuration misses (recall at 0.65 >= 0.5 at a false-positive rate <= 0.005) is not asserted.
"""

from __future__ import annotations

import pytest

import radarmap

CAR_PARK = ["source={type: simulator, scene: carpark}",
            "grid={resolution_m: 0.25, size_m: [145.0, 85.0], origin_m: [-25.0, -30.0]}", "output.exporters=[]"]
CONSTANT = ["likelihood.type=constant", "filter={type: binary_bayes, clamp_min: null, clamp_max: null}",
            "output.exporters=[]"]
LEARNED = ["filter={type: moment}", "likelihood.non_detection=snr_prior", "likelihood.shadow_snr_db=null",
           "output.exporters=[]"]
FILTERS = {"moment": "filter={type: moment}", "particle": "filter={type: particle, n_particles: 100}"}


def metrics_of(config: str, overrides: list[str], out) -> dict:
    report = radarmap.run(config, overrides=overrides, out=out)
    assert report.record["scans"]["processed"] == 198
    return report.record["metrics"]


@pytest.fixture(scope="module")
def car_park(tmp_path_factory):
    runs = {name: metrics_of("recommended", [*CAR_PARK, keys], tmp_path_factory.mktemp(name))
            for name, keys in FILTERS.items()}
    runs["constant"] = metrics_of("experiment2", CONSTANT, tmp_path_factory.mktemp("constant"))
    runs["learned"] = metrics_of("experiment2", LEARNED, tmp_path_factory.mktemp("learned"))
    return runs


@pytest.mark.slow
@pytest.mark.heavy
@pytest.mark.xdist_group("recommended")
@pytest.mark.parametrize("filter_name", list(FILTERS))
def test_the_recommended_pipeline_on_the_car_park(car_park, filter_name):
    ours, constant, learned = car_park[filter_name], car_park["constant"], car_park["learned"]
    # measured (moment / particle): ROC AUC 0.914 / 0.905 against the constant map's 0.757
    assert ours["roc_auc"] > constant["roc_auc"]
    # average precision 0.350 / 0.346: 2.29 / 2.26 times the constant map's 0.153 (issue 14: 1.3)
    assert ours["average_precision"] >= 1.3 * constant["average_precision"]
    # Brier score 0.0312 / 0.0308 against the constant map's 0.0320 (issue 14: at most it)
    assert ours["brier"] <= constant["brier"]
    # the standard deviation tracks the error: rank correlation 0.961 / 0.978
    assert ours["std_error_spearman"] > 0.5
    # the false-positive rate at 0.65 is below 0.6 times that of experiment 2's learned-prior map
    # (OS at 1e-6, no contexts, no peaks): 0.0089 / 0.0088 against 0.025
    assert ours["false_positive_rate_at_065"] < 0.6 * learned["false_positive_rate_at_065"]


def test_the_recommended_pipeline_maps_the_real_oxford_scans(oxford_path, tmp_path):
    report = radarmap.run("recommended", overrides=[f"source.path={oxford_path}", "source.max_scans=6",
                                                    "output.exporters=[npz]"], out=tmp_path)
    record = report.record
    assert record["scans"]["processed"] == 6
    contexts = record["reports"]["likelihood"]["contexts"]
    assert set(contexts) == {"near", "shadow", "clear"}
    assert all(c["bins_counted"] > 0 and 0.0 < c["empirical_pfa"] < 0.5 for c in contexts.values())
    assert record["predictive_score"]["scans_scored"] == 1          # six scans after a warm-up of five
    assert (tmp_path / "map.npz").is_file()
