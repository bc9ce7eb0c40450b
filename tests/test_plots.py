"""Sweep figures and the summary table, on a synthetic sweep folder written by hand."""

from __future__ import annotations

import csv
import itertools
import statistics
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from radarmap import DataError
from radarmap.metrics import (
    average_precision,
    brier_score,
    calibration_curve,
    expected_calibration_error,
    log_loss,
    metric_names,
    rates_at,
    roc_auc,
    roc_curve,
    uncertainty_correlation,
)
from radarmap.study.plots import (
    METRIC_LABELS,
    axis_positions,
    calibration_figure,
    configuration_label,
    densify_roc,
    format_value,
    interpolate_roc,
    line_styles,
    metric_figure,
    panels,
    plot_sweep,
    pool_calibration,
    roc_figure,
    summary_table,
    sweep_note,
)
from radarmap.study.results import METRIC_COLUMNS, Curves, columns, read_curves, read_sweep, write_curves

SWEPT = {"detector.type": ["ca", "os"], "detector.pfa": [1e-3, 1e-6]}
SEEDS = (0, 1)
FAILED = ("r_os_1e-6_1",)


def synthetic_run(rng: np.random.Generator, separation: float, n_cells: int = 3000) -> tuple[dict, dict]:
    """Metrics (as radarmap.metrics.evaluate names them) and curves of a random map of rare occupied cells."""
    occupied = rng.random(n_cells) < 0.04
    logit = separation * (occupied - 0.5) * 2.0 + rng.normal(0.0, 1.5, n_cells) - 1.5
    p = np.round(1.0 / (1.0 + np.exp(-logit)), 3)
    recall, fpr_065 = rates_at(p, occupied, 0.65)
    metrics = {"cells_scored": n_cells, "cells_occupied": int(occupied.sum()), "roc_auc": roc_auc(p, occupied),
               "average_precision": average_precision(p, occupied), "brier": brier_score(p, occupied),
               "log_loss": log_loss(p, occupied), "ece": expected_calibration_error(p, occupied),
               "recall_at_065": recall, "false_positive_rate_at_065": fpr_065,
               "std_error_spearman": uncertainty_correlation(np.sqrt(p * (1 - p)), np.abs(p - occupied))}
    fpr, tpr = roc_curve(p, occupied)
    predicted, observed, count = calibration_curve(p, occupied)
    return metrics, {"roc_fpr": fpr, "roc_tpr": tpr, "calibration_predicted": predicted,
                     "calibration_observed": observed, "calibration_count": count}


def write_sweep(directory: Path, swept: dict = SWEPT, seeds=SEEDS, failed=FAILED) -> list[dict]:
    """A sweep folder as ``radarmap sweep`` writes it; returns the rows (metrics as floats)."""
    rng = np.random.default_rng(7)
    rows = []
    for indices in itertools.product(*(range(len(v)) for v in swept.values())):
        values = tuple(v[i] for v, i in zip(swept.values(), indices))
        for seed in seeds:
            run = "r_" + "_".join(format_value(v) for v in values) + f"_{seed}"
            row = {"run": run, "seed": seed, **dict(zip(swept, values)), "folder": f"runs/{run}"}
            if run in failed:
                rows.append({**row, "status": "failed", "error": "config error: detector.pfa: boom"})
                continue
            quality = np.mean([i / max(len(v) - 1, 1) for i, v in zip(indices, swept.values())])
            separation = 0.8 + 0.6 * quality + 0.1 * seed
            metrics, curves = synthetic_run(rng, separation)
            (directory / row["folder"]).mkdir(parents=True)
            np.savez(directory / row["folder"] / "curves.npz", **curves)
            rows.append({**row, "status": "ok", "error": "", **metrics, "wall_time_s": 1.5, "scans_per_second": 9.0})
    with open(directory / "results.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, columns(list(swept)), restval="")
        writer.writeheader()
        writer.writerows({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()} for row in rows)
    return rows


def edit_results(directory: Path, edit) -> Path:
    """Apply ``edit(rows as lists of strings)`` to results.csv in place."""
    path = directory / "results.csv"
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    rows = edit(rows)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        csv.writer(handle).writerows(rows)
    return path


@pytest.fixture
def sweep_dir(tmp_path: Path) -> Path:
    write_sweep(tmp_path)
    return tmp_path


@pytest.mark.slow
def test_plot_sweep_writes_every_figure_as_a_readable_png(sweep_dir):
    written = plot_sweep(sweep_dir)
    expected = {"roc.png", "calibration.png", "metric_vs_detector.type.png", "metric_vs_detector.pfa.png"}
    assert {p.name for p in written} == expected
    for path in written:
        assert path.parent == sweep_dir and path.is_file()
        with Image.open(path) as image:
            assert image.format == "PNG"
            image.verify()
        with Image.open(path) as image:
            assert image.width >= 700 and image.height >= 450
            colours = image.convert("RGB").getcolors(maxcolors=1_000_000)
            assert len(colours) > 50                        # lines, text and colours, not a blank page
    assert not list(sweep_dir.glob(".*.tmp"))


def test_summary_table_is_mean_and_std_over_seeds_by_hand(sweep_dir):
    rows = write_sweep(sweep_dir / "again")
    table = summary_table(sweep_dir / "again").splitlines()
    header = [c.strip() for c in table[0].strip("|").split("|")]
    assert header == ["detector.type", "detector.pfa", "seeds", *(short for short, _ in METRIC_LABELS.values())]
    body = [[c.strip() for c in line.strip("|").split("|")] for line in table[2:]]
    # sorted by configuration: type alphabetically, then pfa by size
    assert [r[:2] for r in body] == [["ca", "1e-6"], ["ca", "1e-3"], ["os", "1e-6"], ["os", "1e-3"]]
    for cells in body:
        ok = [r for r in rows if format_value(r["detector.type"]) == cells[0]
              and format_value(r["detector.pfa"]) == cells[1] and r["status"] == "ok"]
        for metric, cell in zip(METRIC_LABELS, cells[3:]):
            values = [r[metric] for r in ok]
            if len(values) == 1:
                assert cell == f"{values[0]:.3f}"
            else:
                assert cell == f"{statistics.mean(values):.3f} ± {statistics.stdev(values):.3f}"
    assert body[2][2] == "1 of 2" and body[0][2] == "2"          # os, 1e-6 lost its seed 1


@pytest.mark.slow
def test_a_run_without_curves_is_left_out_of_the_curves_only(sweep_dir):
    (sweep_dir / "runs" / "r_ca_1e-3_0" / "curves.npz").unlink()
    assert {p.name for p in plot_sweep(sweep_dir)} >= {"roc.png", "calibration.png"}
    note = sweep_note(read_sweep(sweep_dir), ["r_ca_1e-3_0"])
    assert note == (f"{sweep_dir.name}: 7 ok runs (4 configurations x up to 2 seeds); "
                    "1 failed and skipped (r_os_1e-6_1); "
                    "1 without curves (r_ca_1e-3_0)")


@pytest.mark.slow
def test_many_configurations_become_small_multiples(tmp_path):
    swept = {"detector.type": ["ca", "os", "so", "go"], "detector.pfa": [1e-5, 1e-3],
             "filter.type": ["bayes", "moment"]}
    write_sweep(tmp_path, swept, seeds=(0,), failed=())
    sweep = read_sweep(tmp_path)
    curves = {r.run: read_curves(tmp_path / r.folder / "curves.npz") for r in sweep.ok_runs}
    roc = roc_figure(sweep, curves, tmp_path / "roc.png")
    calibration = calibration_figure(sweep, curves, tmp_path / "calibration.png")
    metric = metric_figure(sweep, "detector.pfa", tmp_path / "metric.png")   # 8 lines: 4 colours x 2 styles
    with Image.open(roc) as a, Image.open(calibration) as b, Image.open(metric) as c:
        assert a.width > 2 * a.height and b.width > b.height and c.width > 2 * c.height       # 4 x 2 panels
    assert summary_table(tmp_path).count("\n") == 2 + 16 - 1


def test_many_lines_share_a_colour_or_a_style():
    others = list(itertools.product(["ca", "os"], [1e-5, 1e-4, 1e-3, 1e-2]))
    styles, order, columns = line_styles(others)
    assert len({colour for colour, _, _ in styles}) == 4 and {s for _, s, _ in styles} == {"-", "--"}
    assert styles[0][0] == styles[4][0] and styles[0][1] != styles[4][1]       # ca and os at pfa 1e-5
    assert [others[i] for i in order[:2]] == [("ca", 1e-5), ("os", 1e-5)] and columns == 4
    few, order, _ = line_styles(others[:3])
    assert len({colour for colour, _, _ in few}) == 3 and order == [0, 1, 2]


@pytest.mark.slow
def test_no_curves_at_all_still_draws_the_metrics(sweep_dir):
    for path in sweep_dir.glob("runs/*/curves.npz"):
        path.unlink()
    assert {p.name for p in plot_sweep(sweep_dir)} == {"metric_vs_detector.type.png", "metric_vs_detector.pfa.png"}


def drop_column(name):
    def edit(rows):
        i = rows[0].index(name)
        return [r[:i] + r[i + 1:] for r in rows]
    return edit


def set_cell(line, column, text):
    def edit(rows):
        rows[line - 1][rows[0].index(column)] = text
        return rows
    return edit


def fail_all(rows):
    status, error = rows[0].index("status"), rows[0].index("error")
    for row in rows[1:]:
        row[status], row[error] = "failed", "source error: no scans"
    return rows


def clear_metrics(rows):
    for row in rows[1:]:
        for c in METRIC_COLUMNS:
            row[rows[0].index(c)] = ""
    return rows


@pytest.mark.parametrize("edit, message", [
    (drop_column("roc_auc"), r"results\.csv: header lacks column\(s\) roc_auc"),
    (drop_column("seed"), r"results\.csv: header lacks column\(s\) seed"),
    (set_cell(3, "roc_auc", "0.9x"), r"results\.csv: row 3 \(run 'r_ca_1e-3_1'\): column 'roc_auc' is '0.9x', "
                                     r"expected a number"),
    (set_cell(2, "seed", "one"), r"results\.csv: row 2 \(run 'r_ca_1e-3_0'\): column 'seed' is 'one', "
                                 r"expected an integer"),
    (set_cell(4, "status", "done"), r"row 4 \(run 'r_ca_1e-6_0'\): column 'status' is 'done', expected 'ok' or"),
    (set_cell(5, "folder", ""), r"row 5 \(run 'r_ca_1e-6_1'\): column 'folder' is empty"),
    (lambda rows: rows[:2] + [rows[2][:-1]] + rows[3:], r"results\.csv: row 3 has \d+ fields, expected \d+"),
    (fail_all, r"results\.csv: no run succeeded \(8 failed; first error: r_ca_1e-3_0: source error: no scans\)"),
    (lambda rows: [], r"results\.csv: is empty"),
    (lambda rows: [["run", "status", "error", *rows[0][4:]]] + rows[1:], r"header lacks column\(s\) seed"),
])
def test_malformed_results_are_data_errors_naming_file_row_and_column(sweep_dir, edit, message):
    path = edit_results(sweep_dir, edit)
    for call in (plot_sweep, summary_table):
        with pytest.raises(DataError, match=message) as caught:
            call(sweep_dir)
        assert str(path) in str(caught.value)


def test_missing_results_and_runs_without_metrics(tmp_path, sweep_dir):
    with pytest.raises(DataError, match=rf"{tmp_path / 'nowhere' / 'results.csv'}: no such file"):
        plot_sweep(tmp_path / "nowhere")
    (tmp_path / "latin1").mkdir()
    (tmp_path / "latin1" / "results.csv").write_bytes("run,status\nr\xe9,ok\n".encode("latin-1"))
    with pytest.raises(DataError, match=r"latin1/results\.csv: cannot read as a UTF-8 CSV file"):
        summary_table(tmp_path / "latin1")
    edit_results(sweep_dir, clear_metrics)
    with pytest.raises(DataError, match=r"none of the 7 ok runs has metrics"):
        plot_sweep(sweep_dir)
    assert "n/a" in summary_table(sweep_dir)


def test_a_corrupt_curves_file_is_a_data_error_naming_it(sweep_dir):
    bad = sweep_dir / "runs" / "r_os_1e-3_0" / "curves.npz"
    np.savez(bad, roc_fpr=np.zeros(3))
    with pytest.raises(DataError, match=rf"{bad}: lacks array\(s\) roc_tpr"):
        plot_sweep(sweep_dir)
    bad.write_bytes(b"not a zip")
    with pytest.raises(DataError, match=rf"{bad}: not a readable .npz file"):
        plot_sweep(sweep_dir)


def test_curves_written_by_the_sweep_read_back(tmp_path):
    _, arrays = synthetic_run(np.random.default_rng(1), 1.0, n_cells=500)
    read = read_curves(write_curves(tmp_path / "curves.npz", arrays))
    for name, array in arrays.items():
        np.testing.assert_array_equal(getattr(read, name), array)
    assert read_curves(tmp_path / "none.npz") is None


def test_the_schema_takes_the_metrics_from_radarmap_metrics():
    assert METRIC_COLUMNS == metric_names()
    assert columns(["detector.pfa"]) == ["run", "status", "error", "seed", "detector.pfa", *metric_names(),
                                         "predictive_log_likelihood", "predictive_roc_auc",
                                         "predictive_reference_log_likelihood", "predictive_reference_roc_auc",
                                         "wall_time_s", "scans_per_second", "folder"]
    assert set(METRIC_LABELS) <= set(METRIC_COLUMNS)


def test_swept_values_are_parsed_as_yaml_wrote_them(sweep_dir):
    sweep = read_sweep(sweep_dir)
    assert sweep.keys == ("detector.type", "detector.pfa")
    assert {r.values for r in sweep.runs} == {("ca", 1e-3), ("ca", 1e-6), ("os", 1e-3), ("os", 1e-6)}
    assert [r.run for r in sweep.failed_runs] == list(FAILED)
    assert list(sweep.configurations()) == [("ca", 1e-6), ("ca", 1e-3), ("os", 1e-6), ("os", 1e-3)]


def test_interpolated_roc_keeps_the_area_and_follows_vertical_rises():
    rng = np.random.default_rng(1)
    labels = np.r_[rng.random(400) < 0.1, np.ones(20, bool)]
    scores = np.r_[np.round(rng.random(400) + 0.5 * labels[:400], 1), np.full(20, 0.55)]   # ties; 0.55 occupied only
    fpr, tpr = roc_curve(scores, labels)
    assert np.any(np.diff(fpr[1:]) == 0)                        # a vertical rise inside the curve
    between = np.setdiff1d(rng.random(300), fpr)
    segment = [next(i for i in range(fpr.size - 1) if fpr[i] < g < fpr[i + 1]) for g in between]   # by brute force
    expected = [tpr[i] + (g - fpr[i]) / (fpr[i + 1] - fpr[i]) * (tpr[i + 1] - tpr[i]) for g, i in zip(between, segment)]
    assert interpolate_roc(fpr, tpr, between) == pytest.approx(expected, abs=1e-12)
    assert interpolate_roc(fpr, tpr, fpr) == pytest.approx([tpr[fpr == f].max() for f in fpr])
    rise = interpolate_roc(np.array([0.0, 0.5, 0.5, 1.0]), np.array([0.0, 0.2, 0.8, 1.0]), np.array([0.25, 0.5, 0.75]))
    assert rise == pytest.approx([0.1, 0.8, 0.9])               # into the rise, at it, after it
    dense_fpr, dense_tpr = densify_roc(fpr, tpr, np.logspace(-3, 0, 50))
    assert dense_fpr.size == fpr.size + 50 and np.all(np.diff(dense_fpr) >= 0) and np.all(np.diff(dense_tpr) >= 0)
    assert np.trapezoid(dense_tpr, dense_fpr) == pytest.approx(roc_auc(scores, labels), abs=1e-12)


def test_calibration_bins_pool_by_count():
    a = Curves(np.empty(0), np.empty(0), np.array([0.1, np.nan]), np.array([0.0, np.nan]), np.array([3, 0]))
    b = Curves(np.empty(0), np.empty(0), np.array([0.2, 0.9]), np.array([1.0, 0.5]), np.array([1, 2]))
    predicted, observed, count = pool_calibration([a, b])
    assert count.tolist() == [4, 2]
    assert predicted == pytest.approx([(3 * 0.1 + 0.2) / 4, 0.9]) and observed == pytest.approx([0.25, 0.5])
    empty = pool_calibration([a])
    assert np.isnan(empty[0][1]) and np.isnan(empty[1][1])


def test_labels_axes_and_small_multiples():
    keys = ("detector.type", "detector.pfa", "filter.type")
    assert configuration_label(keys, ("os", 1e-6, "moment")) == "os, pfa 1e-6, moment"
    assert configuration_label((), ()) == "all runs"
    assert [format_value(v) for v in (1e-6, 2.5e-10, 0.001, 0.25, 20, 1e12, 0)] == ["1e-6", "2.5e-10", "1e-3", "0.25",
                                                                              "20", "1e12", "0"]
    assert axis_positions([1e-6, 1e-4, 1e-3])[1] == "log"
    assert axis_positions([1e-6, 1e-4, 1e-3])[0] == pytest.approx([-6, -4, -3])
    assert axis_positions([10, 20, 40])[1] == "linear" and axis_positions(["ca", 3])[1] == "categories"
    few = list(itertools.product(["ca", "os"], [1e-6, 1e-3]))
    assert len(panels(keys[:2], few)) == 1
    many = list(itertools.product(["ca", "os"], [1e-6, 1e-4, 1e-3], ["bayes", "moment"]))
    layout = panels(keys, many)
    assert [p.title for p in layout] == ["ca, pfa 1e-6", "ca, pfa 1e-4", "ca, pfa 1e-3", "os, pfa 1e-6",
                                         "os, pfa 1e-4", "os, pfa 1e-3"]
    assert [label for _, _, label in layout[0].lines] == ["bayes", "moment"]
    assert layout[0].lines[1][1] == layout[3].lines[1][1]        # one colour per filter across panels


def test_the_predictive_score_figure_and_its_rank_correlation(tmp_path):
    from scipy.stats import spearmanr

    from radarmap.study.plots import predictive_figure, spearman

    rng = np.random.default_rng(2)
    x, y = rng.random(12), rng.random(12)
    y[3] = y[5]                                                     # a tie
    assert spearman(x, y) == pytest.approx(spearmanr(x, y).statistic, abs=1e-12)
    assert np.isnan(spearman(x, np.ones(12)))
    write_sweep(tmp_path)
    path = tmp_path / "results.csv"
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:
        if row["status"] == "ok":
            auc = float(row["roc_auc"])
            row.update(predictive_log_likelihood=-1 + auc, predictive_roc_auc=auc,
                       predictive_reference_log_likelihood=-2 + auc, predictive_reference_roc_auc=auc - 0.1)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    sweep = read_sweep(tmp_path)
    assert sweep.ok_runs[0].predictive["predictive_roc_auc"] == sweep.ok_runs[0].metrics["roc_auc"]
    written = predictive_figure(sweep, tmp_path / "predictive_score.png")
    with Image.open(written) as image:
        assert image.format == "PNG" and len(image.convert("RGB").getcolors(maxcolors=1_000_000)) > 50
    # a sweep written before the score, or without it, has no such figure
    write_sweep(tmp_path / "old")
    assert predictive_figure(read_sweep(tmp_path / "old"), tmp_path / "x.png") is None
