"""Sweeps on a local Dask cluster: rows, identity with single runs, resumption, failures."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from radarmap import ConfigError, MissingExtra, read_config
from radarmap.cli import main
from radarmap.config import apply_overrides, load_config, locate_config
from radarmap.mapio import read_map_npz
from radarmap.study.results import RESULTS_FILE, columns
from radarmap.study.sweep import execute_run, parse_grid, plan_runs, run_sweep

SMALL = ["source.n_scans=6", "source.n_azimuths=100"]
GRID = [("detector.pfa", ["1e-3", "1e-5"]), ("filter.type", ["binary_bayes", "moment"])]


def base():
    return apply_overrides(load_config(locate_config("default")), SMALL)


def rows_of(folder):
    with (folder / RESULTS_FILE).open(newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.mark.slow
def test_a_2x2_sweep_on_two_workers_equals_the_runs_one_by_one(tmp_path, capsys):
    said = []
    report = run_sweep(base(), GRID, seeds=[3], out=tmp_path / "sweep", workers=2, say=said.append)
    assert (report.planned, report.ok, report.failed, report.skipped) == (4, 4, 0, 0)
    rows = rows_of(tmp_path / "sweep")
    assert list(rows[0]) == columns(["detector.pfa", "filter.type"])
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    assert said[0] == "sweep     4 runs on a local cluster of 2 workers" and said[-1].startswith("[4/4] ")
    for row in rows:
        single = tmp_path / "single" / row["run"]
        argv = ["run", "default", "--quiet", "--out", str(single), *(f"--set={s}" for s in SMALL),
                f"--set=detector.pfa={row['detector.pfa']}", f"--set=filter.type={row['filter.type']}", "--set=seed=3"]
        assert main(argv) == 0
        metrics = json.loads((single / "run.json").read_text())["metrics"]
        for name, value in metrics.items():
            assert float(row[name]) == pytest.approx(value, rel=1e-12), name
        swept = read_map_npz(tmp_path / "sweep" / row["folder"] / "map.npz")
        np.testing.assert_array_equal(swept.mean, read_map_npz(single / "map.npz").mean)
        curves = np.load(tmp_path / "sweep" / row["folder"] / "curves.npz")
        assert curves["roc_fpr"][-1] == curves["roc_tpr"][-1] == 1.0


@pytest.mark.slow
def test_an_interrupted_sweep_skips_the_runs_done_and_a_failing_run_is_recorded(tmp_path):
    log = tmp_path / "log"
    assert main(["simulate", "--out", str(log), "--set", "n_scans=5", "--set", "n_azimuths=60"]) == 0
    pngs = sorted((log / "radar").glob("*.png"))
    good = pngs[3].read_bytes()
    pngs[3].write_bytes(b"not a png")                       # runs that read 4 scans or more fail there
    config = load_config(log / "log.yaml")
    grid = [("source.max_scans", ["2", "5"]), ("detector.pfa", ["1e-3", "1e-4"])]
    out = tmp_path / "sweep"
    report = run_sweep(config, grid, seeds=[0], out=out, workers=2, say=lambda text: None)
    assert (report.ok, report.failed) == (2, 2)
    failed = [r for r in rows_of(out) if r["status"] == "failed"]
    assert sorted(r["source.max_scans"] for r in failed) == ["5", "5"]
    assert all(f"{pngs[3]}: cannot decode PNG" in r["error"] and r["roc_auc"] == "" for r in failed)

    # started again: the two done are skipped, the two failed run again (and fail again)
    said = []
    report = run_sweep(config, grid, seeds=[0], out=out, workers=2, say=said.append)
    assert (report.skipped, report.ok, report.failed) == (2, 0, 2)
    assert said[0] == f"sweep     2 of 4 runs already done in {out / RESULTS_FILE}; running the other 2"
    assert len(rows_of(out)) == 4

    # a run cut off before its row was written is run again; the others are not
    rows = rows_of(out)
    with (out / RESULTS_FILE).open("w", newline="") as handle:
        writer = csv.DictWriter(handle, list(rows[0]))
        writer.writeheader()
        writer.writerows(r for r in rows if not (r["status"] == "ok" and r["detector.pfa"] == "1e-4"))
    pngs[3].write_bytes(good)                            # and the log is mended
    report = run_sweep(config, grid, seeds=[0], out=out, workers=1, say=lambda text: None)
    assert (report.skipped, report.ok, report.failed) == (1, 3, 0)
    assert sorted(r["status"] for r in rows_of(out)) == ["ok"] * 4


def test_a_sweep_with_a_failed_run_exits_with_its_own_status(tmp_path, capsys):
    """A script or a cluster job starting a sweep learned of no failure: the exit status was 0
    whatever the runs did."""
    from radarmap.cli import EXIT_RUNS_FAILED

    log = tmp_path / "log"
    assert main(["simulate", "--out", str(log), "--set", "n_scans=3", "--set", "n_azimuths=40"]) == 0
    sorted((log / "radar").glob("*.png"))[1].write_bytes(b"not a png")     # the second scan
    argv = ["sweep", str(log / "log.yaml"), "--workers", "1"]
    capsys.readouterr()
    assert main([*argv, "--grid", "source.max_scans=1,3", "--out", str(tmp_path / "a")]) == EXIT_RUNS_FAILED
    err = capsys.readouterr().err
    assert f"radarmap: sweep: 1 of 2 runs failed; their errors are in {tmp_path / 'a' / RESULTS_FILE}" in err
    assert sorted(r["status"] for r in rows_of(tmp_path / "a")) == ["failed", "ok"]
    assert main([*argv, "--grid", "source.max_scans=1", "--out", str(tmp_path / "b")]) == 0
    # started again with a smaller plan: the failed run it no longer holds keeps its row (it was
    # dropped, and the failure with it)
    assert main([*argv, "--grid", "source.max_scans=1", "--out", str(tmp_path / "a")]) == 0
    assert sorted((r["source.max_scans"], r["status"]) for r in rows_of(tmp_path / "a")) == [("1", "ok"),
                                                                                              ("3", "failed")]


def test_a_restart_reruns_what_the_base_config_changed_and_keeps_rows_the_plan_no_longer_holds(tmp_path, monkeypatch):
    """A base config changed between two starts: its runs are not taken as done (they were, by
    their ids alone). A restart with fewer seeds keeps the other seeds' rows (it deleted them).
    A relative --out is the sweep's own folder, not the workers'."""
    monkeypatch.chdir(tmp_path)
    small = ["source.n_scans=2", "source.n_azimuths=40", "output.exporters=[]"]
    grid = [("detector.pfa", ["1e-3"])]
    out = Path("sweep")                                  # relative
    quiet = lambda text: None  # noqa: E731
    report = run_sweep(read_config("default", small), grid, seeds=[0, 1], out=out, workers=1, say=quiet)
    assert report.ok == 2 and (tmp_path / "sweep" / "runs").is_dir()
    said = []
    changed = read_config("default", [*small, "source.n_scans=3"])
    report = run_sweep(changed, grid, seeds=[0], out=out, workers=1, say=said.append)
    assert (report.skipped, report.ok) == (0, 1) and "another configuration" in said[0]
    rows = rows_of(tmp_path / "sweep")
    assert sorted(r["run"] for r in rows) == ["detector.pfa=1e-3,seed=0", "detector.pfa=1e-3,seed=1"]
    record_path = tmp_path / "sweep" / "runs" / "detector.pfa=1e-3,seed=0" / "run.json"
    record = json.loads(record_path.read_text())
    assert record["config"]["source"]["n_scans"] == 3
    # a run recorded before run.json held the score's warm-up is not taken as another configuration
    del record["config"]["output"]["predictive_warm_up_scans"]
    record_path.write_text(json.dumps(record))
    report = run_sweep(changed, grid, seeds=[0], out=out, workers=1, say=quiet)
    assert (report.skipped, report.ok) == (1, 0)


def test_a_run_the_sweep_tries_again_after_a_stop_at_the_memory_limit_starts_afresh(tmp_path):
    """A run stopped at its memory limit leaves a checkpoint in its folder; a plain run there is
    refused (it would overwrite the state), but the sweep owns the folder and runs it again
    from the start, as it runs every failed run again."""
    folder = tmp_path / "runs" / "one"
    folder.mkdir(parents=True)
    (folder / "checkpoint.npz").write_bytes(b"an earlier attempt's state")
    spec = plan_runs(parse_grid(["detector.pfa=1e-3"]), seeds=[0])[0]
    row = execute_run(apply_overrides(base(), ["source.n_scans=2"]), spec, str(folder))
    assert row["status"] == "ok", row
    assert not (folder / "checkpoint.npz").exists() and (folder / "run.json").exists()


def test_the_plan_is_the_cartesian_product_with_every_seed():
    runs = plan_runs(parse_grid(["detector.pfa=1e-3,1e-4", "filter.type=moment,particle,evidential"]), seeds=[0, 1])
    assert len(runs) == 12 and len({r.run_id for r in runs}) == 12
    assert runs[0].run_id == "detector.pfa=1e-3,filter.type=moment,seed=0"
    assert runs[0].overrides == ["detector.pfa=1e-3", "filter.type=moment", "seed=0"]


@pytest.mark.parametrize("grid, message", [
    (["detector.pfa"], "expected KEY=V1,V2,..."),
    (["detector.pfa=1e-3,"], "--grid 'detector.pfa=1e-3,': an empty value"),
    (["detector.pfa=1e-3,1e-3"], "a value is given twice"),
    (["detector.pfa=1e-3,0.001"], "a value is given twice"),               # one number, two spellings
    (["grid.resolution_m=1,1.0"], "a value is given twice"),               # an integer and a float
    (["grid.size_m=[100,80],[100.0,80]"], "a value is given twice"),
    (["detector.pfa=1e-3", "detector.pfa=1e-4"], "--grid detector.pfa: given twice"),
    (["seed=1,2"], "the seed is swept with --seeds N"),
])
def test_bad_grids(grid, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_grid(grid)


def test_values_that_are_lists_and_values_that_a_folder_name_would_merge():
    grid = parse_grid(["grid.size_m=[100, 80],[145, 85]", "source.path=sim log,sim_log"])
    assert grid[0] == ("grid.size_m", ["[100, 80]", "[145, 85]"])
    runs = plan_runs(grid, [0])
    assert len({r.run_id for r in runs}) == 4                          # sim log and sim_log: two folders
    assert runs[0].overrides[0] == "grid.size_m=[100, 80]"


def test_a_long_run_id_is_cut_to_a_folder_name_file_systems_take():
    """A sweep of many keys made ids of 300 characters and more: the run mapped, then could not
    write its folder (file name too long). Now a name over 200 characters is cut, with its hash."""
    grid = parse_grid([f"detector.{key}=1,2" for key in ("n_train", "n_guard", "min_reference")]
                      + [f"source.{'x' * 60}{i}=a,b" for i in range(4)])
    runs = plan_runs(grid, [0])
    assert max(len(r.run_id) for r in runs) <= 200 and len({r.run_id for r in runs}) == len(runs)


def test_a_bad_value_fails_before_any_cluster_starts(tmp_path, capsys):
    code = main(["sweep", "default", "--grid", "detector.pfa=1e-3,2", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 1 and err.startswith("radarmap: config error: run detector.pfa=2,seed=0: detector.pfa: must be in")
    assert not (tmp_path / "s").exists()


def test_results_of_another_sweep_are_not_mixed_in(tmp_path):
    out = tmp_path / "s"
    out.mkdir()
    (out / RESULTS_FILE).write_text("run,status,error,seed,filter.type\n")
    with pytest.raises(ConfigError, match="holds another sweep's columns"):
        run_sweep(base(), GRID, seeds=[0], out=out, say=lambda text: None)


@pytest.fixture
def without_dask(monkeypatch):
    """Make dask and distributed look uninstalled."""
    for name in ("dask", "distributed", "dask.distributed"):
        monkeypatch.setitem(sys.modules, name, None)


def test_the_sweep_module_imports_without_dask():
    code = "\n".join([*(f"sys.modules[{name!r}] = None" for name in ("dask", "distributed", "dask.distributed")),
                      "import radarmap.cli, radarmap.study.sweep",
                      f"print(len(radarmap.study.sweep.plan_runs({GRID!r}, [0])))"])
    done = subprocess.run([sys.executable, "-c", "import sys\n" + code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["4"]


def test_without_dask_a_sweep_says_which_extra_to_install(tmp_path, capsys, without_dask):
    message = "radarmap sweep needs the optional package dask: pip install 'radarmap[dask]'"
    with pytest.raises(MissingExtra) as caught:
        run_sweep(base(), GRID, seeds=[0], out=tmp_path / "s", say=lambda text: None)
    assert str(caught.value) == message
    assert main(["sweep", "default", "--grid", "detector.pfa=1e-3", "--out", str(tmp_path / "s")]) == 1
    assert capsys.readouterr().err == f"radarmap: {message}\n"
    assert not (tmp_path / "s").exists()
