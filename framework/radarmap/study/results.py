"""The files of a sweep folder, written by the sweep and read by the plots: one schema for both.

``results.csv`` has a row per run and these columns, in order (see :func:`columns`):
``run``, ``status`` (``ok`` or ``failed``), ``error``, ``seed``, one column per swept config
key, the metrics of :func:`radarmap.metrics.evaluate` (:data:`METRIC_COLUMNS`, empty for a
failed run or one without ground truth), the next-scan predictive score
(:data:`PREDICTIVE_COLUMNS`, :mod:`radarmap.predictive`; a results file written before it has
none), ``wall_time_s``, ``scans_per_second`` and the run's ``folder`` (relative to the sweep
folder). Every run scored against ground truth also has
``<folder>/curves.npz`` with the arrays :data:`CURVE_ARRAYS` of :func:`radarmap.metrics.curves`.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, DataError
from ..files import atomic_write
from ..mapio import read_arrays
from ..metrics import metric_names

RESULTS_FILE = "results.csv"
RUNS_FOLDER = "runs"
CURVES_FILE = "curves.npz"
LEADING_COLUMNS = ("run", "status", "error", "seed")
METRIC_COLUMNS = metric_names()
#: the predictive score under the run's own likelihoods and under the reference model
PREDICTIVE_COLUMNS = ("predictive_log_likelihood", "predictive_roc_auc", "predictive_reference_log_likelihood",
                      "predictive_reference_roc_auc")
TIMING_COLUMNS = ("wall_time_s", "scans_per_second")
REQUIRED_COLUMNS = LEADING_COLUMNS + METRIC_COLUMNS + ("folder",)
STATUSES = ("ok", "failed")
CURVE_ARRAYS = ("roc_fpr", "roc_tpr", "calibration_predicted", "calibration_observed", "calibration_count")


def columns(keys: Sequence[str]) -> list[str]:
    """The header of the ``results.csv`` of a sweep over ``keys``.

    Parameters
    ----------
    keys : sequence of str
        The swept config keys (``detector.pfa``), in the order of the grid.

    Returns
    -------
    list of str
    """
    return [*LEADING_COLUMNS, *keys, *METRIC_COLUMNS, *PREDICTIVE_COLUMNS, *TIMING_COLUMNS, "folder"]


def predictive_columns(score: Mapping[str, Any] | None) -> dict[str, float | None]:
    """The :data:`PREDICTIVE_COLUMNS` of a run from its ``run.json``'s ``predictive_score``."""
    score = score or {}
    own, reference = score.get("own") or {}, score.get("reference") or {}
    return dict(zip(PREDICTIVE_COLUMNS, (own.get("log_likelihood_per_bin"), own.get("roc_auc"),
                                         reference.get("log_likelihood_per_bin"), reference.get("roc_auc"))))


#: a swept value as read back from ``results.csv`` (see :func:`parse_value`)
Value = int | float | str


@dataclass(frozen=True, slots=True)
class Run:
    """One row of ``results.csv``.

    ``values`` holds the swept values in the order of ``Sweep.keys``; ``metrics`` maps every
    metric column to a float (NaN where empty) and is empty for a failed run; ``predictive``
    likewise the predictive score's columns, where the file has them.
    """

    run: str
    status: str
    error: str
    seed: int
    values: tuple[Value, ...]
    metrics: dict[str, float] = field(default_factory=dict)
    folder: str = ""
    predictive: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True, slots=True)
class Sweep:
    """The contents of a sweep folder's ``results.csv``; ``path`` is that file."""

    path: Path
    keys: tuple[str, ...]
    runs: tuple[Run, ...]

    @property
    def ok_runs(self) -> tuple[Run, ...]:
        return tuple(r for r in self.runs if r.ok)

    @property
    def failed_runs(self) -> tuple[Run, ...]:
        return tuple(r for r in self.runs if not r.ok)

    def configurations(self, *, ok_only: bool = True) -> dict[tuple[Value, ...], list[Run]]:
        """Runs grouped by their swept values, in sorted order of the values."""
        groups: dict[tuple[Value, ...], list[Run]] = {}
        for run in (self.ok_runs if ok_only else self.runs):
            groups.setdefault(run.values, []).append(run)
        return {values: groups[values] for values in sorted(groups, key=sort_key)}


@dataclass(frozen=True, slots=True)
class Curves:
    """A run's ``curves.npz``: ROC points and calibration bins (see :func:`radarmap.metrics.curves`)."""

    roc_fpr: np.ndarray
    roc_tpr: np.ndarray
    calibration_predicted: np.ndarray
    calibration_observed: np.ndarray
    calibration_count: np.ndarray


# ---------------------------------------------------------------------------------------- reading


def parse_value(text: str) -> Value:
    """A swept value as YAML wrote it: an int, a finite float, or else the string itself."""
    for kind in (int, float):
        try:
            value = kind(text)
        except ValueError:
            continue
        if math.isfinite(value):
            return value
    return text


def sort_key(values: Sequence[Value]) -> tuple:
    """Order swept values: numbers by size before strings alphabetically, position by position."""
    return tuple((1, v) if isinstance(v, str) else (0, v) for v in values)


def _number(path: Path, line: int, run: str, column: str, text: str, kind: Callable[[str], float]) -> float:
    try:
        return kind(text)
    except ValueError:
        expected = "an integer" if kind is int else "a number or empty"
        raise DataError(f"{path}: row {line} (run {run!r}): column {column!r} is {text!r}, "
                        f"expected {expected}") from None


def read_sweep(directory: str | Path) -> Sweep:
    """Read ``DIR/results.csv``.

    Rows are numbered as a spreadsheet shows them (the header is row 1).
    Only the ok runs' metrics and folders are checked: a failed run may have stopped before
    writing them.

    Parameters
    ----------
    directory : str or Path
        A sweep folder.

    Returns
    -------
    Sweep

    Raises
    ------
    DataError
        Missing file, missing or misordered columns, a row of the wrong length, an unknown status,
        a malformed number (naming the row, the run and the column), or no ok run.
    """
    path = Path(directory) / RESULTS_FILE
    if not path.is_file():
        raise DataError(f"{path}: no such file; expected the results table that `radarmap sweep` writes")
    try:
        rows = list(csv.reader(io.StringIO(path.read_text(encoding="utf-8"), newline="")))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DataError(f"{path}: cannot read as a UTF-8 CSV file: {exc}") from exc
    header = [name.strip() for name in rows[0]] if rows else []
    keys, index = _columns(path, header)
    runs = [_run(path, line, row, header, keys, index) for line, row in enumerate(rows[1:], start=2) if row]
    sweep = Sweep(path=path, keys=keys, runs=tuple(runs))
    if not sweep.ok_runs:
        first = f"; first error: {sweep.failed_runs[0].run}: {sweep.failed_runs[0].error}" if sweep.runs else ""
        raise DataError(f"{path}: no run succeeded ({len(sweep.failed_runs)} failed{first}); nothing to plot")
    return sweep


def _columns(path: Path, header: list[str]) -> tuple[tuple[str, ...], dict[str, int]]:
    """The swept keys (the columns between ``seed`` and ``cells_scored``) and each column's index."""
    if not header:
        raise DataError(f"{path}: is empty; expected a header starting {','.join(LEADING_COLUMNS)}")
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise DataError(f"{path}: header lacks column(s) {', '.join(missing)}; expected "
                        f"{','.join(LEADING_COLUMNS)},<swept keys>,{','.join(METRIC_COLUMNS)},...,folder")
    repeated = sorted({c for c in header if header.count(c) > 1})
    if repeated:
        raise DataError(f"{path}: column(s) {', '.join(repeated)} appear more than once in the header")
    first, last = header.index("seed") + 1, header.index(METRIC_COLUMNS[0])
    if first > last:
        raise DataError(f"{path}: column 'seed' comes after {METRIC_COLUMNS[0]!r}; expected the swept keys "
                        "between them")
    return tuple(header[first:last]), {name: i for i, name in enumerate(header)}


def _run(path: Path, line: int, row: list[str], header: list[str], keys: tuple[str, ...],
         index: dict[str, int]) -> Run:
    if len(row) != len(header):
        raise DataError(f"{path}: row {line} has {len(row)} fields, expected {len(header)} (one per header column)")
    name, status = row[index["run"]], row[index["status"]].strip()
    if status not in STATUSES:
        raise DataError(f"{path}: row {line} (run {name!r}): column 'status' is {status!r}, expected 'ok' or 'failed'")
    seed = int(_number(path, line, name, "seed", row[index["seed"]], int))
    values = tuple(parse_value(row[index[key]].strip()) for key in keys)
    if status == "failed":
        return Run(name, status, row[index["error"]], seed, values)
    metrics = {c: _number(path, line, name, c, row[index[c]].strip() or "nan", float) for c in METRIC_COLUMNS}
    predictive = {c: _number(path, line, name, c, row[index[c]].strip() or "nan", float)
                  for c in PREDICTIVE_COLUMNS if c in index}
    folder = row[index["folder"]].strip()
    if not folder:
        raise DataError(f"{path}: row {line} (run {name!r}): column 'folder' is empty, expected the run's output "
                        "folder")
    return Run(name, status, row[index["error"]], seed, values, metrics, folder, predictive)


def read_curves(path: str | Path) -> Curves | None:
    """Read a run's ``curves.npz``; None if there is no such file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Curves or None
        Every array flattened to float.

    Raises
    ------
    DataError
        An unreadable file, a missing array, or arrays of mismatched shapes.
    """
    path = Path(path)
    if not path.is_file():
        return None
    arrays = read_arrays(path, CURVE_ARRAYS)
    curves = Curves(**{name: np.asarray(arrays[name], dtype=float).ravel() for name in CURVE_ARRAYS})
    if curves.roc_fpr.size != curves.roc_tpr.size:
        raise DataError(f"{path}: roc_fpr has {curves.roc_fpr.size} points but roc_tpr {curves.roc_tpr.size}")
    sizes = {curves.calibration_predicted.size, curves.calibration_observed.size, curves.calibration_count.size}
    if len(sizes) != 1:
        raise DataError(f"{path}: calibration_predicted, calibration_observed and calibration_count differ in length")
    return curves


# ---------------------------------------------------------------------------------------- writing


def write_curves(path: str | Path, arrays: Mapping[str, np.ndarray]) -> Path:
    """Write a run's ``curves.npz`` (the dict :func:`radarmap.metrics.curves` returns), atomically.

    Returns
    -------
    Path
    """
    def write(tmp: str) -> None:
        with open(tmp, "wb") as handle:            # a file object: np.savez would add ".npz" to a name
            np.savez(handle, **arrays)

    return atomic_write(path, write)


def read_rows(path: str | Path, header: Sequence[str]) -> dict[str, dict[str, str]]:
    """The rows of an earlier run of this sweep, ok or failed, by run id.

    Parameters
    ----------
    path : str or Path
        A ``results.csv``; none there means no earlier run.
    header : sequence of str
        This sweep's :func:`columns`.

    Returns
    -------
    dict of str to dict
        The rows as :class:`csv.DictReader` reads them (every value a string).

    Raises
    ------
    ConfigError
        If the file holds another sweep's columns.
    """
    path = Path(path)
    if not path.is_file():
        return {}
    with path.open(newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        if reader.fieldnames != list(header):
            raise ConfigError(f"{path}: holds another sweep's columns ({', '.join(reader.fieldnames or [])}); "
                              "give this sweep another --out")
        return {row["run"]: row for row in reader}


def write_results(path: str | Path, header: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    """Replace ``results.csv`` atomically by the header and ``rows``.

    Returns
    -------
    Path
    """
    def write(tmp: str) -> None:
        with open(tmp, "w", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, header)
            writer.writeheader()
            writer.writerows(rows)

    return atomic_write(path, write)


def append_result(path: str | Path, header: Sequence[str], row: Mapping[str, Any]) -> None:
    """Append a run's row to ``results.csv`` and flush it to disk.

    Keys not in the header are left out; None is written as an empty field.
    """
    with Path(path).open("a", newline="", encoding="utf-8") as handle:
        csv.DictWriter(handle, header, extrasaction="ignore").writerow(
            {k: ("" if v is None else v) for k, v in row.items()})
        handle.flush()
        os.fsync(handle.fileno())
