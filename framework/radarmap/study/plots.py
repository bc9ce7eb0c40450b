"""Figures and a table of a parameter sweep: the plotting half of ``radarmap sweep``.

A sweep folder holds ``results.csv`` and the runs' ``curves.npz`` (see
:mod:`radarmap.study.results` for both).

A *configuration* is one combination of the swept values; its runs differ only in the seed.
Everything here pools the seeds of a configuration: means and sample standard deviations
(``ddof=1``) over seeds, ROC curves averaged on a common false-positive-rate grid, calibration
bins pooled by their cell counts. Failed runs are skipped and counted in a note on every figure.
"""

from __future__ import annotations

import math
import re
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..errors import DataError
from ..files import atomic_write
from .results import CURVES_FILE, PREDICTIVE_COLUMNS, Curves, Sweep, Value, read_curves, read_sweep, sort_key

#: metric column -> (short name for tables, axis title with the better direction)
METRIC_LABELS = {
    "roc_auc": ("ROC AUC", "ROC AUC (higher is better)"),
    "average_precision": ("average precision", "average precision (higher is better)"),
    "brier": ("Brier", "Brier score (lower is better)"),
    "log_loss": ("log loss", "log loss (lower is better)"),
    "ece": ("ECE", "expected calibration error (lower is better)"),
    "recall_at_065": ("recall at 0.65", "recall at p > 0.65 (higher is better)"),
    "false_positive_rate_at_065": ("false-positive rate at 0.65", "false-positive rate at p > 0.65 (lower is better)"),
    "std_error_spearman": ("Spearman(std, error)", "Spearman(std, |error|) (higher is better)"),
}
#: a single panel holds at most this many configurations; more are split into small multiples
MAX_LINES_PER_PANEL = 6
#: a numeric swept key whose largest value is at least this many times its smallest is drawn on a log axis
LOG_AXIS_RATIO = 100.0
#: calibration bins with fewer cells than this (seeds pooled) are drawn hollow and not joined by the line
MIN_BIN_CELLS = 30
#: the lowest false-positive rate the ROC axis shows, whatever the number of free cells
MIN_FPR = 1e-6
DPI = 100


# ---------------------------------------------------------------------------------------- pooling


def mean_and_std(values: Sequence[float]) -> tuple[float, float, int]:
    """Mean, sample standard deviation (``ddof=1``, NaN for one value) and count of the finite values."""
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        return math.nan, math.nan, 0
    std = float(np.std(finite, ddof=1)) if finite.size > 1 else math.nan
    return float(np.mean(finite)), std, int(finite.size)


def interpolate_roc(fpr: np.ndarray, tpr: np.ndarray, fpr_grid: np.ndarray) -> np.ndarray:
    """True-positive rate of a ROC curve at each of ``fpr_grid``, linear between its points.

    A tie of occupied cells alone makes the curve rise vertically (several points at one
    false-positive rate): between two rates the line runs from the last point of the lower one
    to the first point of the higher one, and exactly at such a rate the highest point counts.
    """
    fpr, tpr = np.asarray(fpr, dtype=float), np.asarray(tpr, dtype=float)
    grid = np.asarray(fpr_grid, dtype=float)
    left = np.clip(np.searchsorted(fpr, grid, side="right") - 1, 0, fpr.size - 1)
    right = np.minimum(left + 1, fpr.size - 1)
    span = fpr[right] - fpr[left]
    weight = np.clip((grid - fpr[left]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    return tpr[left] + weight * (tpr[right] - tpr[left])


def densify_roc(fpr: np.ndarray, tpr: np.ndarray, fpr_grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A ROC curve's points with its interpolated points at ``fpr_grid`` inserted.

    A long straight segment (a tie of many cells) then stays straight in linear rates when drawn
    on a log axis, where two points alone would be joined by a straight line in log space.
    Both rates never decrease along the curve, so sorting by them restores its order.
    """
    on_grid = interpolate_roc(fpr, tpr, fpr_grid)
    fpr, tpr = np.r_[np.asarray(fpr, dtype=float), fpr_grid], np.r_[np.asarray(tpr, dtype=float), on_grid]
    order = np.lexsort((tpr, fpr))
    return fpr[order], tpr[order]


def fpr_grid(curves: Sequence[Curves], n_points: int = 200) -> np.ndarray:
    """A common false-positive-rate grid: 0, then log-spaced from the smallest positive rate to 1.

    The smallest positive rate is rounded down to a power of ten and kept at ``MIN_FPR`` or above.
    """
    positive = [c.roc_fpr[c.roc_fpr > 0].min() for c in curves if np.any(c.roc_fpr > 0)]
    lowest = max(min(positive, default=1e-3), MIN_FPR)
    return np.r_[0.0, np.logspace(math.floor(math.log10(lowest)), 0.0, n_points)]


def pool_calibration(curves: Sequence[Curves]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Calibration bins of several runs pooled by count.

    Returns
    -------
    predicted, observed : ndarray, shape (n_bins,)
        Count-weighted mean predicted probability and frequency of occupied cells (NaN where empty).
    count : ndarray of int, shape (n_bins,)
    """
    count = np.sum([c.calibration_count for c in curves], axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        predicted, observed = (
            np.sum([np.nan_to_num(getattr(c, name)) * c.calibration_count for c in curves], axis=0) / count
            for name in ("calibration_predicted", "calibration_observed"))
    return np.where(count > 0, predicted, np.nan), np.where(count > 0, observed, np.nan), count.astype(int)


# ---------------------------------------------------------------------------------------- labels


def format_value(value: Value) -> str:
    """A swept value as a reader writes it: ``1e-6``, ``1e-3``, ``0.25``, ``20``, ``os``.

    Numbers below 0.01 or from 1e5 up are written as powers of ten, without padding zeros.
    """
    if isinstance(value, str):
        return value
    if value == 0 or 0.01 <= abs(value) < 1e5:
        return f"{value:g}"
    mantissa, exponent = f"{value:.6e}".split("e")
    return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"


def value_label(key: str, value: Value) -> str:
    """A string value alone (``os``); a number after its key's last part (``pfa 1e-6``)."""
    return format_value(value) if isinstance(value, str) else f"{key.rsplit('.', 1)[-1]} {format_value(value)}"


def configuration_label(keys: Sequence[str], values: Sequence[Value]) -> str:
    """``os, pfa 1e-6, moment`` for ``detector.type, detector.pfa, filter.type``."""
    return ", ".join(value_label(k, v) for k, v in zip(keys, values)) or "all runs"


def plus_minus(mean: float, std: float, digits: int = 3) -> str:
    """``0.951 ± 0.004``; the mean alone without a spread; ``n/a`` without a mean."""
    if not math.isfinite(mean):
        return "n/a"
    return f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if math.isfinite(std) else "")


def most_seeds(sweep: Sweep) -> int:
    """The largest number of ok runs of any configuration."""
    return max(len(runs) for runs in sweep.configurations().values())


def sweep_note(sweep: Sweep, without_curves: Sequence[str] = ()) -> str:
    """What a figure shows and leaves out: the runs, the failed ones, the ok ones without curves
    (no ``curves.npz``, or a ROC curve left empty by a class without cells)."""
    def listed(names: Sequence[str]) -> str:
        return ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")

    most = most_seeds(sweep)
    fewer = any(len(runs) < most for runs in sweep.configurations().values())
    parts = [f"{len(sweep.ok_runs)} ok runs ({len(sweep.configurations())} configurations x "
             f"{'up to ' if fewer else ''}{most} seed{'' if most == 1 else 's'})"]
    failed = [r.run for r in sweep.failed_runs]
    if failed:
        parts.append(f"{len(failed)} failed and skipped ({listed(failed)})")
    if without_curves:
        parts.append(f"{len(without_curves)} without curves ({listed(list(without_curves))})")
    return f"{sweep.path.parent.name}: " + "; ".join(parts)


def _curves_note(sweep: Sweep, curves: dict[str, Curves]) -> str:
    return sweep_note(sweep, [r.run for r in sweep.ok_runs if r.run not in curves])


def _fewer_seeds(n: int, most: int) -> str:
    """`` (1 seed)`` where a configuration has fewer seeds than the sweep's most, else nothing."""
    return "" if n == most else f" ({n} seed{'' if n == 1 else 's'})"


def _colours(n: int) -> list:
    name = "tab10" if n <= 10 else "tab20" if n <= 20 else "viridis"
    cmap = colormaps[name]
    return [cmap(i) for i in range(n)] if n <= 20 else [cmap(i / max(n - 1, 1)) for i in range(n)]


@dataclass(frozen=True, slots=True)
class Panel:
    """One axes of a small-multiples figure: its title and its configurations, each with a colour and label."""

    title: str
    lines: list[tuple[tuple[Value, ...], object, str]]


def distinct_values(configurations: Sequence[tuple[Value, ...]], k: int) -> list[Value]:
    """The sorted distinct values of swept key number ``k``."""
    return sorted({c[k] for c in configurations}, key=lambda v: sort_key([v]))


def panels(keys: Sequence[str], configurations: Sequence[tuple[Value, ...]]) -> list[Panel]:
    """Lay out configurations: one panel if there are few, else small multiples.

    With more than ``MAX_LINES_PER_PANEL`` configurations, one swept key (the last one with at
    most ten values, else the one with fewest) becomes the colour within a panel, and every
    combination of the other keys gets its own panel.
    """
    if len(configurations) <= MAX_LINES_PER_PANEL or len(keys) < 2:
        colours = _colours(len(configurations))
        return [Panel("", [(c, colours[i], configuration_label(keys, c)) for i, c in enumerate(configurations)])]
    distinct = [distinct_values(configurations, k) for k in range(len(keys))]
    small = [k for k in range(len(keys)) if len(distinct[k]) <= 10]
    colour_key = small[-1] if small else min(range(len(keys)), key=lambda k: len(distinct[k]))
    colours = dict(zip(distinct[colour_key], _colours(len(distinct[colour_key]))))
    others = [k for k in range(len(keys)) if k != colour_key]
    groups: dict[tuple[Value, ...], list[tuple[Value, ...]]] = {}
    for c in configurations:
        groups.setdefault(tuple(c[k] for k in others), []).append(c)
    return [Panel(configuration_label([keys[k] for k in others], rest),
                  [(c, colours[c[colour_key]], value_label(keys[colour_key], c[colour_key])) for c in members])
            for rest, members in groups.items()]


def grid_shape(n_panels: int) -> tuple[int, int]:
    """Rows and columns of a small-multiples grid: one, two or four columns."""
    n_cols = 4 if n_panels > 4 else 2 if n_panels > 1 else 1
    return math.ceil(n_panels / n_cols), n_cols


def _new_figure(width_in: float, height_in: float) -> Figure:
    figure = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(figure)
    figure.get_layout_engine().set(w_pad=0.08, h_pad=0.08, wspace=0.07, hspace=0.04)
    return figure


def _title(figure: Figure, title: str, note: str) -> None:
    """A figure's title and, below it, the note wrapped to the figure's width."""
    width_chars = int(figure.get_figwidth() * 13)
    figure.suptitle(textwrap.fill(title, width_chars) + "\n" + textwrap.fill(note, width_chars), fontsize=10)


def _save(figure: Figure, path: Path) -> Path:
    return atomic_write(path, lambda tmp: figure.savefig(tmp, format="png", dpi=DPI))


# ---------------------------------------------------------------------------------------- figures


def roc_figure(sweep: Sweep, curves: dict[str, Curves], path: Path) -> Path:
    """ROC curves per configuration: every seed thin, the mean over seeds thick.

    The false-positive rate is on a log axis: occupied cells are rare, so a map is used at
    false-positive rates of a few percent and below, which a linear axis squeezes into its left
    edge. The mean curve averages the seeds' true-positive rates on a common grid
    (:func:`fpr_grid`); the legend gives the mean ROC AUC ± its standard deviation over seeds.
    """
    groups, most = sweep.configurations(), most_seeds(sweep)
    grid = fpr_grid(list(curves.values()))
    layout = panels(sweep.keys, list(groups))
    n_rows, n_cols = grid_shape(len(layout))
    single = len(layout) == 1
    figure = _new_figure(7.5 if single else 5.2 * n_cols, 6.3 if single else 4.6 * n_rows + 0.6)
    axes = figure.subplots(n_rows, n_cols, squeeze=False, sharex=True, sharey=True).ravel()
    for ax in axes[len(layout):]:
        ax.set_visible(False)
    for ax in axes[max(len(layout) - n_cols, 0):len(layout)]:
        ax.tick_params(labelbottom=True)                # the lowest panel of its column
    for ax, panel in zip(axes, layout):
        ax.plot(grid[1:], grid[1:], ls=":", color="0.4", lw=1, label="chance")
        for values, colour, label in panel.lines:
            runs = [r for r in groups[values] if r.run in curves]
            for run in runs:
                ax.plot(*densify_roc(curves[run.run].roc_fpr, curves[run.run].roc_tpr, grid[1:]), color=colour,
                        lw=0.7, alpha=0.45)
            if runs:
                mean_tpr = np.mean([interpolate_roc(curves[r.run].roc_fpr, curves[r.run].roc_tpr, grid) for r in runs],
                                   axis=0)
                mean, std, n = mean_and_std([r.metrics["roc_auc"] for r in groups[values]])
                ax.plot(grid[1:], mean_tpr[1:], color=colour, lw=2.4,
                        label=f"{label}: AUC {plus_minus(mean, std)}{_fewer_seeds(n, most)}")
        ax.set_xscale("log")
        ax.set_xlim(grid[1], 1.0)
        ax.set_ylim(0.0, 1.0)
        ax.grid(True, alpha=0.3)
        ax.set_title(panel.title, fontsize=10)
        ax.legend(loc="best", fontsize=8, framealpha=0.9)
    figure.supxlabel("false-positive rate (fraction of free cells called occupied, log scale)", fontsize=10)
    figure.supylabel("true-positive rate (fraction of occupied cells found)", fontsize=10)
    _title(figure, "ROC per configuration: thin lines single seeds, thick their mean; AUC: mean ± std over seeds",
           _curves_note(sweep, curves))
    return _save(figure, path)


def calibration_figure(sweep: Sweep, curves: dict[str, Curves], path: Path) -> Path:
    """Reliability diagrams per configuration, the seeds' bins pooled by their counts.

    Above, the frequency of occupied cells against the mean predicted probability per bin (on the
    diagonal when calibrated), bins of fewer than ``MIN_BIN_CELLS`` cells hollow and apart from the
    line, as their frequency is mostly noise; below, the fraction of scored cells in each bin, on
    a log axis, since most cells of a map sit in one or two bins.
    """
    groups, most = sweep.configurations(), most_seeds(sweep)
    layout = panels(sweep.keys, list(groups))
    n_rows, n_cols = grid_shape(len(layout))
    single = len(layout) == 1
    figure = _new_figure(7.0 if single else 4.8 * n_cols, 7.0 if single else 5.4 * n_rows + 0.6)
    spec = figure.add_gridspec(2 * n_rows, n_cols, height_ratios=[3.0, 1.2] * n_rows)
    first_top = first_bottom = None
    for i, panel in enumerate(layout):
        row, col = divmod(i, n_cols)
        top = figure.add_subplot(spec[2 * row, col], sharex=first_top, sharey=first_top)
        bottom = figure.add_subplot(spec[2 * row + 1, col], sharex=top, sharey=first_bottom)
        first_top, first_bottom = first_top or top, first_bottom or bottom
        top.plot([0, 1], [0, 1], ls=":", color="0.4", lw=1, label="calibrated")
        for values, colour, label in panel.lines:
            pooled = [curves[r.run] for r in groups[values] if r.run in curves]
            if not pooled:
                continue
            predicted, observed, count = pool_calibration(pooled)
            sparse = count < MIN_BIN_CELLS
            top.plot(predicted, np.where(sparse, np.nan, observed), marker="o", ms=4, color=colour, lw=1.6,
                     label=label + _fewer_seeds(len(pooled), most))
            top.plot(predicted[sparse], observed[sparse], ls="none", marker="o", ms=4, mfc="white", mec=colour)
            centres = (np.arange(count.size) + 0.5) / count.size
            bottom.plot(centres, np.where(count > 0, count / max(count.sum(), 1), np.nan), marker="o", ms=3,
                        color=colour, lw=1.2)
        top.set(xlim=(-0.02, 1.02), ylim=(-0.02, 1.02))
        top.set_title(panel.title, fontsize=10)
        top.tick_params(labelbottom=False)
        top.grid(True, alpha=0.3)
        top.legend(loc="best", fontsize=8, framealpha=0.9)
        bottom.set_yscale("log")
        bottom.grid(True, alpha=0.3)
        if col == 0:
            top.set_ylabel("observed frequency of occupied cells")
            bottom.set_ylabel("fraction of cells")
        else:
            top.tick_params(labelleft=False)
            bottom.tick_params(labelleft=False)
        if i + n_cols >= len(layout):
            bottom.set_xlabel("predicted probability of occupancy")
    _title(figure, f"Calibration per configuration, seeds pooled (hollow: bins of fewer than {MIN_BIN_CELLS} "
           "cells); below: the fraction of cells per bin", _curves_note(sweep, curves))
    return _save(figure, path)


def axis_positions(values: Sequence[Value]) -> tuple[np.ndarray, str]:
    """Where sorted distinct swept values go on an x axis, and the axis's scale.

    Numbers spanning at least ``LOG_AXIS_RATIO`` (all positive) go at their log10 (``"log"``),
    other numbers at themselves (``"linear"``), strings or mixtures at 0, 1, 2, ... (``"categories"``).
    """
    if all(not isinstance(v, str) for v in values):
        numbers = np.asarray(values, dtype=float)
        if numbers.min() > 0 and numbers.max() >= LOG_AXIS_RATIO * numbers.min():
            return np.log10(numbers), "log"
        return numbers, "linear"
    return np.arange(len(values), dtype=float), "categories"


def line_styles(others: Sequence[tuple[Value, ...]]) -> tuple[list[tuple[object, str, str]], list[int], int]:
    """Colour, line style and marker for each combination of the other swept keys, and a legend order.

    With more than ``MAX_LINES_PER_PANEL`` lines and two or more other keys, the key with the
    fewest values (at most four) sets the line style and marker and the rest the colour, so that
    lines sharing a value look alike; the legend then has a column per colour (up to six) and a
    row per style. Otherwise every line has its own colour.

    Returns
    -------
    styles : list of (colour, line style, marker), one per line
    legend_order : list of int
        Line indices in the order the legend lists them (filled column by column).
    legend_columns : int
    """
    n_keys = len(others[0]) if others else 0
    if len(others) > MAX_LINES_PER_PANEL and n_keys >= 2:
        distinct = [distinct_values(others, k) for k in range(n_keys)]
        k = min(range(n_keys), key=lambda i: len(distinct[i]))
        if len(distinct[k]) <= 4:
            rest = sorted({o[:k] + o[k + 1:] for o in others}, key=sort_key)
            colours = dict(zip(rest, _colours(len(rest))))
            looks = dict(zip(distinct[k], zip(["-", "--", "-.", ":"], ["o", "s", "^", "D"])))
            order = sorted(range(len(others)), key=lambda i: (rest.index(others[i][:k] + others[i][k + 1:]),
                                                              distinct[k].index(others[i][k])))
            return ([(colours[o[:k] + o[k + 1:]], *looks[o[k]]) for o in others], order,
                    min(len(rest), 6))
    return [(colour, "-", "o") for colour in _colours(len(others))], list(range(len(others))), min(len(others), 4)


def metric_figure(sweep: Sweep, key: str, path: Path) -> Path:
    """Every metric against one swept key: a line per combination of the other keys.

    Points are means over seeds, error bars standard deviations over seeds (hollow markers:
    a single seed, no spread); lines are shifted a little sideways so that their error bars do
    not hide each other.
    """
    k = sweep.keys.index(key)
    others = [i for i in range(len(sweep.keys)) if i != k]
    groups = sweep.configurations()
    xs = distinct_values(list(groups), k)
    positions, scale = axis_positions(xs)
    where = dict(zip(xs, positions))
    lines = sorted({tuple(values[i] for i in others) for values in groups}, key=sort_key)
    spacing = float(np.min(np.diff(positions))) if len(positions) > 1 else 1.0
    half_width = min(0.12, 0.03 * (len(lines) - 1)) * spacing
    shifts = np.linspace(-half_width, half_width, len(lines))
    styles, legend_order, legend_columns = line_styles(lines)
    hollow = most_seeds(sweep) > 1 and any(len(runs) == 1 for runs in groups.values())
    figure = _new_figure(17.0, 8.0)
    axes = figure.subplots(2, 4, sharex=True).ravel()
    for ax, metric in zip(axes, METRIC_LABELS):
        drawn = False
        for line, shift, (colour, style, marker) in zip(lines, shifts, styles):
            points = sorted((where[values[k]] + shift, *mean_and_std([r.metrics[metric] for r in runs]))
                            for values, runs in groups.items() if tuple(values[i] for i in others) == line)
            x, mean, std, n = np.array(points).T
            drawn |= bool(np.isfinite(mean).any())
            ax.errorbar(x, mean, yerr=np.nan_to_num(std), color=colour, ls=style, marker=marker, ms=5, lw=1.4,
                        capsize=3, label=configuration_label([sweep.keys[i] for i in others], line))
            if hollow:
                ax.plot(x[n == 1], mean[n == 1], ls="none", marker=marker, ms=5, mfc="white", mec=colour, zorder=3)
        ax.set_title(METRIC_LABELS[metric][1], fontsize=10)
        ax.grid(True, alpha=0.3)
        if not drawn:
            ax.text(0.5, 0.5, "no values (no ground truth)", transform=ax.transAxes, ha="center", color="0.4")
    axes[0].set_xticks(positions, [format_value(v) for v in xs], rotation=45 if len(xs) > 6 else 0)
    axes[0].set_xlim(positions[0] - 0.5 * spacing, positions[-1] + 0.5 * spacing)
    for ax in axes[4:]:
        ax.set_xlabel(key + (" (log scale)" if scale == "log" else ""))
    if len(lines) > 1:
        handles, labels = axes[0].get_legend_handles_labels()
        figure.legend([handles[i] for i in legend_order], [labels[i] for i in legend_order],
                      loc="outside lower center", ncols=legend_columns, fontsize=9,
                      title=", ".join(sweep.keys[i] for i in others), title_fontsize=9)
    _title(figure, f"Metrics against {key}: mean over seeds, error bars one standard deviation"
           + (" (hollow markers: a single seed)" if hollow else ""), sweep_note(sweep))
    return _save(figure, path)


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rank correlation (average ranks for ties): Pearson's of the ranks."""
    from scipy.stats import rankdata

    rx, ry = rankdata(x), rankdata(y)
    if np.ptp(rx) == 0 or np.ptp(ry) == 0:
        return math.nan
    return float(np.corrcoef(rx, ry)[0, 1])


def predictive_figure(sweep: Sweep, path: Path) -> Path | None:
    """The next-scan predictive score of every configuration against its ground-truth ROC AUC
    (means over seeds), with the rank correlation; None where no run has both."""
    rows = []
    for values, runs in sweep.configurations().items():
        scored = [r for r in runs if math.isfinite(r.metrics.get("roc_auc", math.nan))
                  and all(math.isfinite(r.predictive.get(c, math.nan)) for c in PREDICTIVE_COLUMNS)]
        if scored:
            rows.append((values, np.mean([r.metrics["roc_auc"] for r in scored]),
                         [np.mean([r.predictive[c] for r in scored]) for c in PREDICTIVE_COLUMNS]))
    if len(rows) < 2:
        return None
    figure = _new_figure(11.0, 7.5)
    truth = [r[1] for r in rows]
    labels = ("log-likelihood per bin, own likelihoods (nats)", "ROC AUC, own likelihoods",
              "log-likelihood per bin, reference model (nats)", "ROC AUC, reference model")
    for i, label in enumerate(labels):
        axes = figure.add_subplot(2, 2, i + 1)
        score = [r[2][i] for r in rows]
        colours = _colours(len(rows))
        for (values, x, ys), colour in zip(rows, colours):
            axes.scatter(x, ys[i], color=colour, s=24, label=configuration_label(sweep.keys, values))
        axes.set_xlabel("ground-truth ROC AUC")
        axes.set_ylabel(label)
        axes.set_title(f"Spearman rank correlation {spearman(truth, score):.2f}", fontsize=10)
        axes.grid(alpha=0.3)
    if len(rows) <= 16:
        figure.axes[0].legend(fontsize=6, loc="best")
    _title(figure, "Next-scan predictive score against the ground truth, per configuration (mean over seeds)",
           sweep_note(sweep))
    return _save(figure, path)


def _file_name(key: str) -> str:
    return "metric_vs_" + re.sub(r"[^A-Za-z0-9._-]", "_", key) + ".png"


def plot_sweep(directory: str | Path) -> list[Path]:
    """Draw a sweep folder's figures into the folder.

    Writes ``roc.png`` and ``calibration.png`` (if any ok run has a ``curves.npz``),
    ``metric_vs_<key>.png`` for every swept key, and ``predictive_score.png`` (the next-scan
    predictive score against the ground-truth AUC) where runs have both. Failed runs are skipped, and counted in a note
    on every figure; an ok run without ``curves.npz`` is left out of the curve figures.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    DataError
        A missing or malformed ``results.csv`` (see :func:`~radarmap.study.results.read_sweep`),
        an unreadable ``curves.npz``, or no ok run with metrics.
    """
    directory = Path(directory)
    sweep = read_sweep(directory)
    if not any(math.isfinite(v) for r in sweep.ok_runs for v in r.metrics.values()):
        raise DataError(f"{sweep.path}: none of the {len(sweep.ok_runs)} ok runs has metrics (is there ground "
                        "truth?); nothing to plot")
    curves = {}
    for run in sweep.ok_runs:
        found = read_curves(directory / run.folder / CURVES_FILE)
        if found is not None and found.roc_fpr.size:
            curves[run.run] = found
    written = []
    if curves:
        written.append(roc_figure(sweep, curves, directory / "roc.png"))
        written.append(calibration_figure(sweep, curves, directory / "calibration.png"))
    written.extend(metric_figure(sweep, key, directory / _file_name(key)) for key in sweep.keys)
    predictive = predictive_figure(sweep, directory / "predictive_score.png")
    if predictive is not None:
        written.append(predictive)
    return written


def summary_table(directory: str | Path) -> str:
    """A markdown table of every metric's mean ± standard deviation over seeds, per configuration.

    One row per configuration in sorted order, a column per swept key, then ``seeds`` (the ok
    runs, "k of n" where some failed), then the metrics with three decimals.
    """
    sweep = read_sweep(directory)
    header = [*sweep.keys, "seeds", *(METRIC_LABELS[m][0] for m in METRIC_LABELS)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for values, runs in sweep.configurations(ok_only=False).items():
        ok = [r for r in runs if r.ok]
        cells = [format_value(v) for v in values]
        cells.append(str(len(ok)) if len(ok) == len(runs) else f"{len(ok)} of {len(runs)}")
        cells.extend(plus_minus(*mean_and_std([r.metrics[m] for r in ok])[:2]) for m in METRIC_LABELS)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
