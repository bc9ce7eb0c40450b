"""Parameter sweeps on Dask: the Cartesian product of a grid over a base config, one task per run.

Each run is the run ``radarmap run CONFIG --set KEY=VALUE ... --set seed=S --out DIR/runs/ID``
would make, executed as a task on a ``dask.distributed`` cluster (a local one by default),
with its outputs and its ROC and calibration curves (``curves.npz``) in its own folder. Every
finished run appends a row to ``DIR/results.csv``; a sweep started again skips the runs whose
row says ``ok`` and runs the others (failed or never finished) again.
"""

from __future__ import annotations

import csv
import itertools
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .config import RawConfig, apply_overrides, split_override
from .errors import ConfigError, DataError, RadarmapError
from .files import atomic_write
from .metrics import curves

RESULTS_FILE = "results.csv"
RUNS_FOLDER = "runs"
CURVES_FILE = "curves.npz"
METRICS = ("cells_scored", "cells_occupied", "roc_auc", "average_precision", "brier", "log_loss", "ece",
           "recall_at_065", "false_positive_rate_at_065", "std_error_spearman")
TIMINGS = ("wall_time_s", "scans_per_second")


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep.

    Attributes
    ----------
    run_id : str
        ``KEY=VALUE`` pairs and the seed, joined by commas; also the name of its folder.
    values : tuple of (str, str)
        The swept keys and their values, as given on the command line.
    seed : int
    """

    run_id: str
    values: tuple[tuple[str, str], ...]
    seed: int

    @property
    def overrides(self) -> list[str]:
        return [f"{key}={value}" for key, value in self.values] + [f"seed={self.seed}"]


def parse_grid(items: Sequence[str]) -> list[tuple[str, list[str]]]:
    """``KEY=V1,V2,...`` arguments to (key, values), in order.

    Raises
    ------
    ConfigError
        If an item has no ``=``, no value, a repeated value, or a key given twice, or sweeps ``seed``.
    """
    grid: list[tuple[str, list[str]]] = []
    for item in items:
        key, _ = split_override(item, example="detector.pfa=1e-3,1e-4")
        values = [v.strip() for v in item.split("=", 1)[1].split(",")]
        if key == "seed":
            raise ConfigError(f"--grid {item!r}: the seed is swept with --seeds N")
        if any(not v for v in values):
            raise ConfigError(f"--grid {item!r}: an empty value; expected KEY=V1,V2,...")
        if len(set(values)) != len(values):
            raise ConfigError(f"--grid {item!r}: a value is given twice")
        if key in dict(grid):
            raise ConfigError(f"--grid {key}: given twice; give all its values in one --grid")
        grid.append((key, values))
    return grid


def plan_runs(grid: Sequence[tuple[str, Sequence[str]]], seeds: Sequence[int]) -> list[RunSpec]:
    """The Cartesian product of the grid's values, each with every seed."""
    keys = [key for key, _ in grid]
    runs = []
    for combination in itertools.product(*(values for _, values in grid)):
        for seed in seeds:
            pairs = tuple(zip(keys, combination))
            run_id = ",".join([*(f"{k}={v}" for k, v in pairs), f"seed={seed}"])
            runs.append(RunSpec(_safe_name(run_id), pairs, seed))
    return runs


def execute_run(config: RawConfig, spec: RunSpec, folder: str) -> dict[str, Any]:
    """Run one configuration of the sweep into ``folder``; the row for ``results.csv``.

    Runs in a Dask worker. An error of the run is recorded in the row, never raised.
    """
    # imported here so that a worker process loads the pipeline only when it runs one
    from .pipeline import build_pipeline
    from .runner import execute

    os.environ.setdefault("RADARMAP_PROGRESS", "0")
    row: dict[str, Any] = {"run": spec.run_id, "status": "failed", "error": "", "seed": spec.seed,
                           **dict(spec.values), "folder": f"{RUNS_FOLDER}/{spec.run_id}"}
    try:
        assembly = build_pipeline(apply_overrides(config, spec.overrides), output_dir=folder)
        report = execute(assembly, config_file=config.origin)
        if report.truth is not None:
            arrays = curves(report.occupancy_map, report.truth)
            atomic_write(Path(folder) / CURVES_FILE, lambda tmp: _save_npz(tmp, arrays))
        row.update(report.record["metrics"] or {})
        row.update(status="ok", wall_time_s=report.record["wall_time_s"],
                   scans_per_second=report.record["scans_per_second"])
    except RadarmapError as exc:
        row["error"] = str(exc)
    except Exception as exc:  # a bug in a component: recorded, the sweep goes on
        row["error"] = f"{type(exc).__name__}: {exc}"
    return row


@dataclass
class SweepReport:
    """What a sweep did: runs planned, skipped (done before), finished ok and failed."""

    planned: int
    skipped: int
    ok: int
    failed: int
    results: Path


def run_sweep(config: RawConfig, grid: Sequence[tuple[str, Sequence[str]]], *, seeds: Sequence[int],
              out: Path, scheduler: str | None = None, workers: int = 2,
              say: Callable[[str], None] = print) -> SweepReport:
    """Run every configuration of the grid on Dask, appending ``results.csv`` as runs finish.

    Every run's configuration is built first (reading no data), so a bad key or value fails
    the sweep before a cluster starts.

    Raises
    ------
    ConfigError
        If a run's configuration is bad, or ``results.csv`` holds another sweep's columns.
    """
    from .pipeline import build_pipeline

    runs = plan_runs(grid, seeds)
    for spec in runs:
        try:
            build_pipeline(apply_overrides(config, spec.overrides), output_dir=out / RUNS_FOLDER / spec.run_id)
        except ConfigError as exc:
            raise ConfigError(f"run {spec.run_id}: {exc}") from None
    columns = ["run", "status", "error", "seed", *(key for key, _ in grid), *METRICS, *TIMINGS, "folder"]
    results = out / RESULTS_FILE
    done = _completed(results, columns)
    todo = [spec for spec in runs if spec.run_id not in done]
    out.mkdir(parents=True, exist_ok=True)
    _rewrite(results, columns, [done[spec.run_id] for spec in runs if spec.run_id in done])
    report = SweepReport(planned=len(runs), skipped=len(runs) - len(todo), ok=0, failed=0, results=results)
    if report.skipped:
        say(f"sweep     {report.skipped} of {len(runs)} runs already done in {results}; running the other {len(todo)}")
    if not todo:
        return report

    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise DataError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    say(f"sweep     {len(todo)} runs on {'a local cluster of ' + str(workers) + ' workers' if cluster else scheduler}")
    started = time.monotonic()
    try:
        futures = {client.submit(execute_run, config, spec, str(out / RUNS_FOLDER / spec.run_id),
                                 key=f"radarmap-run-{spec.run_id}", pure=False): spec for spec in todo}
        for finished, future in enumerate(as_completed(futures), start=1):
            spec = futures[future]
            try:
                row = future.result()
            except Exception as exc:  # the worker died or the task could not run
                row = {"run": spec.run_id, "status": "failed", "error": f"{type(exc).__name__}: {exc}",
                       "seed": spec.seed, **dict(spec.values), "folder": f"{RUNS_FOLDER}/{spec.run_id}"}
            _append(results, columns, row)
            if row["status"] == "ok":
                report.ok += 1
            else:
                report.failed += 1
            elapsed = time.monotonic() - started
            left = len(todo) - finished
            eta = f", about {_duration(elapsed / finished * left)} left" if left else ""
            outcome = "ok" if row["status"] == "ok" else f"FAILED: {row['error']}"
            say(f"[{finished}/{len(todo)}] {spec.run_id}: {outcome} ({left} left{eta})")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return report


def _completed(results: Path, columns: list[str]) -> dict[str, dict[str, str]]:
    """The rows of an earlier run of this sweep that finished ok, by run id."""
    if not results.is_file():
        return {}
    with results.open(newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        if reader.fieldnames != columns:
            raise ConfigError(f"{results}: holds another sweep's columns ({', '.join(reader.fieldnames or [])}); "
                              "give this sweep another --out")
        return {row["run"]: row for row in reader if row["status"] == "ok"}


def _rewrite(results: Path, columns: list[str], rows: list[dict[str, Any]]) -> None:
    def write(tmp: str) -> None:
        with open(tmp, "w", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, columns)
            writer.writeheader()
            writer.writerows(rows)
    atomic_write(results, write)


def _append(results: Path, columns: list[str], row: dict[str, Any]) -> None:
    with results.open("a", newline="", encoding="utf-8") as handle:
        csv.DictWriter(handle, columns, extrasaction="ignore").writerow(
            {k: ("" if v is None else v) for k, v in row.items()})
        handle.flush()
        os.fsync(handle.fileno())


def _save_npz(path: str, arrays: dict[str, np.ndarray]) -> None:
    with open(path, "wb") as handle:            # a file object: np.savez would add ".npz" to a name
        np.savez(handle, **arrays)


def _safe_name(run_id: str) -> str:
    """A run id usable as a folder name everywhere: other characters become ``_``."""
    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", run_id)


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min"

