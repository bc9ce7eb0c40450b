"""The command line, end to end: outputs, one-line errors, nothing written half."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

from radarmap.cli import main
from radarmap.mapio import read_map_npz, read_truth_npz

SMALL = ["--set", "source.n_scans=6", "--set", "source.n_azimuths=120", "--set", "source.n_bins=300",
         "--set", "source.resolution_m=0.35"]
OUTPUTS = {"map.npz", "map_mean.png", "map_variance.png", "map.pgm", "map.yaml", "trajectory.tum", "run.json"}


def run(argv, capsys):
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_run_writes_every_output_and_a_complete_record(tmp_path, capsys):
    code, out, err = run(["run", *SMALL, "--out", str(tmp_path)], capsys)
    assert code == 0, err
    assert {p.name for p in tmp_path.iterdir()} == OUTPUTS
    record = json.loads((tmp_path / "run.json").read_text())
    assert record["scans"] == {"yielded": 6, "processed": 6, "skipped": 0, "skipped_errors": [], "repeated_times": 0}
    assert record["config"]["source"]["n_scans"] == 6 and record["config"]["filter"]["type"] == "binary_bayes"
    assert {c["slot"] for c in record["components"]} >= {"source", "detector", "filter", "exporter:nav2"}
    assert all(c["distribution"] == "radarmap" and c["version"] for c in record["components"])
    assert set(record["timings_s"]) == {"source", "odometry", "noise_model", "detector", "likelihood", "projection", "score", "filter"}
    assert 0.5 < record["metrics"]["roc_auc"] <= 1.0 and record["metrics"]["cells_scored"] > 1000
    assert sorted(record["outputs"]) == sorted(OUTPUTS)
    occupancy = read_map_npz(tmp_path / "map.npz")
    assert occupancy.observations.sum() > 0 and occupancy.spec.resolution_m == 0.25
    assert "metrics   cells_scored" in out and "wrote" in out


def test_config_errors_are_one_line_without_traceback(tmp_path, capsys):
    code, out, err = run(["run", "--set", "detector.pfaa=1e-3", "--out", str(tmp_path / "o")], capsys)
    assert code == 1 and out == ""
    assert err == ("radarmap: config error: detector.pfaa: unknown parameter (did you mean 'pfa'?); "
                   "accepted: noise_power, pfa\n")
    assert not (tmp_path / "o").exists()
    code, _, err = run(["run", str(tmp_path / "missing.yaml")], capsys)
    assert code == 1 and err.startswith("radarmap: config error: ") and "no such config file" in err
    assert err.count("\n") == 1


def test_debug_shows_the_traceback(capsys):
    code, _, err = run(["--debug", "check", "--set", "detector.type=cfar", "default"], capsys)
    assert code == 1 and "Traceback (most recent call last)" in err
    assert err.rstrip().endswith("radarmap: config error: detector.type: unknown detector 'cfar' (did you mean 'ca'?); available: ca, fixed, go, os, so")


def test_check_catches_components_that_cannot_work_together(capsys):
    code, _, err = run(["check", "default", "--set", "likelihood.pd=1e-5", "--set", "detector.pfa=1e-4"], capsys)
    assert code == 1 and err == ("radarmap: config error: likelihood.pd: 1e-05 is not above the detector's pfa "
                                 "0.0001, so a detection would not be evidence of occupancy\n")


def test_check_prints_the_effective_config(capsys):
    code, out, _ = run(["check", "single_bearing"], capsys)
    assert code == 0 and out.splitlines()[0].endswith("single_bearing.yaml: ok")
    effective = yaml.safe_load(out.split("\n", 1)[1])
    assert effective["source"]["n_bins"] == 800 and effective["detector"]["pfa"] == 1e-6


def test_plugins_lists_kind_name_plugin_and_version(capsys):
    code, out, _ = run(["plugins"], capsys)
    lines = out.splitlines()
    assert code == 0 and lines[0].split() == ["KIND", "NAME", "PLUGIN", "DISTRIBUTION"]
    rows = {tuple(line.split()[:3]) for line in lines[1:]}
    assert ("detector", "fixed", "radarmap_plugins.detectors") in rows
    assert ("source", "oxford", "radarmap_plugins.sources") in rows
    assert ("observer", "(hooks)", "radarmap_plugins.observers.progress") in rows


def test_simulate_then_map_the_log_through_the_oxford_reader(tmp_path, capsys):
    log = tmp_path / "log"
    code, out, err = run(["simulate", "--scene", "carpark", "--out", str(log), "--set", "n_scans=5",
                          "--set", "n_azimuths=120", "--set", "n_bins=300", "--set", "resolution_m=0.35"], capsys)
    assert code == 0, err
    assert len(list((log / "radar").glob("*.png"))) == 5 and (log / "gt" / "radar_odometry.csv").is_file()
    truth = read_truth_npz(log / "truth.npz")
    assert truth.spec.resolution_m == 0.1 and truth.occupied.any()
    assert not [p for p in log.iterdir() if p.name.startswith(".")]
    code, out, err = run(["run", str(log / "log.yaml"), "--out", str(tmp_path / "map")], capsys)
    assert code == 0, err
    record = json.loads((tmp_path / "map" / "run.json").read_text())
    assert record["scans"]["processed"] == 5 and record["config"]["source"]["type"] == "oxford"
    assert record["metrics"]["roc_auc"] > 0.5
    code, _, err = run(["simulate", "--out", str(log)], capsys)
    assert code == 1 and "exists and is not an empty folder" in err


def test_a_run_that_fails_midway_writes_nothing(tmp_path, capsys):
    log = tmp_path / "log"
    assert run(["simulate", "--out", str(log), "--set", "n_scans=4", "--set", "n_azimuths=60",
                "--set", "n_bins=100"], capsys)[0] == 0
    third = sorted((log / "radar").glob("*.png"))[2]
    third.write_bytes(third.read_bytes()[:300])
    out = tmp_path / "out"
    out.mkdir()
    (out / "map.npz").write_bytes(b"an earlier run's map")
    code, _, err = run(["run", str(log / "log.yaml"), "--out", str(out)], capsys)
    assert code == 1
    assert err.startswith(f"radarmap: data error: {third}: cannot decode PNG") and err.count("\n") == 1
    assert [p.name for p in out.iterdir()] == ["map.npz"]
    assert (out / "map.npz").read_bytes() == b"an earlier run's map"


@pytest.mark.slow
def test_the_console_script_and_module_run_from_any_directory(tmp_path):
    env = dict(os.environ, RADARMAP_DISABLE_PLUGIN_AUTOLOAD="1")
    result = subprocess.run([sys.executable, "-m", "radarmap.cli", "check", "default"], cwd=tmp_path,
                            capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 0 and ": ok" in result.stdout
    result = subprocess.run([sys.executable, "-m", "radarmap.cli", "run", "nonexistent"], cwd=tmp_path,
                            capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert result.stderr.startswith("radarmap: config error: nonexistent: no such config file")


@pytest.mark.slow
def test_default_run_maps_the_car_park(tmp_path, capsys):
    """The default pipeline over the whole car park loop: every output, and a map that ranks
    occupied cells well above free ones (the figure reported in the README)."""
    code, _, err = run(["run", "--out", str(tmp_path), "--quiet"], capsys)
    assert code == 0, err
    record = json.loads((tmp_path / "run.json").read_text())
    assert record["scans"]["processed"] == 198
    assert record["metrics"]["roc_auc"] > 0.9
    mean = read_map_npz(tmp_path / "map.npz").mean
    assert np.isfinite(mean).all()


def test_outputs_get_ordinary_file_permissions(tmp_path, capsys):
    assert run(["run", *SMALL, "--set", "source.n_scans=2", "--out", str(tmp_path), "--quiet"], capsys)[0] == 0
    umask = os.umask(0)
    os.umask(umask)
    for path in tmp_path.iterdir():
        assert path.stat().st_mode & 0o777 == 0o666 & ~umask, path.name


def test_a_conflicting_output_leaves_the_folder_as_it_was(tmp_path, capsys):
    (tmp_path / "map.yaml").mkdir()
    (tmp_path / "map.npz").write_bytes(b"an earlier run's map")
    code, _, err = run(["run", *SMALL, "--set", "source.n_scans=2", "--out", str(tmp_path), "--quiet"], capsys)
    assert code == 1 and err.startswith(f"radarmap: data error: {tmp_path / 'map.yaml'}: exists and is a folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.npz", "map.yaml"]
    assert (tmp_path / "map.npz").read_bytes() == b"an earlier run's map"


def test_an_output_folder_that_cannot_be_made_fails_before_reading_data(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, out, err = run(["run", "--out", str(blocker / "out")], capsys)
    assert code == 1 and out == "" and err == f"radarmap: data error: output.dir: {blocker} is a file, so {blocker / 'out'} cannot be an output folder\n"


@pytest.mark.parametrize("argv, message", [
    (["--db-per-count", "0"], "--db-per-count: must be in (0, 2], got 0.0"),
    (["--seed", "-5"], "--seed: must be a non-negative integer, got -5"),
    (["--truth-resolution", "0.0001"], "--truth-resolution: size_m: a grid of"),
    (["--set", "n_scans"], "--set 'n_scans': expected KEY=VALUE, e.g. n_scans=20"),
    (["--set", "n_scan=3"], "source.n_scan: unknown parameter (did you mean 'n_scans'?)"),
])
def test_simulate_checks_its_arguments_before_simulating(tmp_path, capsys, argv, message):
    code, out, err = run(["simulate", "--out", str(tmp_path / "log"), *argv], capsys)
    assert code == 1 and out == "" and message in err and err.count("\n") == 1
    assert not (tmp_path / "log").exists()


def test_evaluate_scores_a_map_against_a_truth_file(tmp_path, capsys):
    log = tmp_path / "log"
    assert run(["simulate", "--out", str(log), "--set", "n_scans=4", "--set", "n_azimuths=100"], capsys)[0] == 0
    assert run(["run", str(log / "log.yaml"), "--out", str(tmp_path / "map"), "--quiet"], capsys)[0] == 0
    code, out, _ = run(["evaluate", str(tmp_path / "map" / "map.npz"), str(log / "truth.npz"), "--json"], capsys)
    assert code == 0
    metrics = json.loads(out)
    recorded = json.loads((tmp_path / "map" / "run.json").read_text())["metrics"]
    assert metrics == pytest.approx(recorded)          # the same figures the run reported
    code, out, _ = run(["evaluate", str(tmp_path / "map" / "map.npz"), str(log / "truth.npz")], capsys)
    assert code == 0 and out.splitlines()[0].startswith("cells_scored")
    code, _, err = run(["evaluate", str(tmp_path / "nope.npz"), str(log / "truth.npz")], capsys)
    assert code == 1 and err == f"radarmap: data error: {tmp_path / 'nope.npz'}: no such file\n"


def test_a_warning_is_one_line_on_the_command_line(monkeypatch, capsys):
    """A warning (an unreachable viewer) showed Python's format: a path into the framework and
    the line of code that warned."""
    import warnings

    from radarmap import cli

    def warns(args):
        warnings.warn("rerun view: the viewer could not be reached", UserWarning, stacklevel=1)
        return 0

    monkeypatch.setitem(cli.COMMANDS, "check", warns)
    assert main(["check", "default"]) == 0
    assert capsys.readouterr().err == "radarmap: warning: rerun view: the viewer could not be reached\n"
    with pytest.warns(UserWarning, match="the viewer could not be reached"):      # --debug: Python's own
        assert main(["--debug", "check", "default"]) == 0
