"""Parameter sweeps on Dask: the Cartesian product of a grid over a base config, one task per run.

Each run is the run ``radarmap run CONFIG --set KEY=VALUE ... --set seed=S --out DIR/runs/ID``
would make (both go through :func:`radarmap.run`), executed as a task on a
``dask.distributed`` cluster (a local one by default), with its outputs and its ROC and
calibration curves (``curves.npz``) in its own folder. Every finished run appends a row to
``DIR/results.csv`` (the schema is :mod:`radarmap.study.results`); a sweep started again skips
the runs whose row says ``ok`` and runs the others (failed or never finished) again.

Dask is optional (``pip install 'radarmap[dask]'``): this module imports without it, and
:func:`run_sweep` raises :class:`radarmap.MissingExtra` when it is not installed.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import re
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..checkpoint import CHECKPOINT_FILE
from ..config import RawConfig, override_value
from ..errors import ConfigError, DataError, MissingExtra, RadarmapError
from ..metrics import curves
from ..plugin_manager import PluginHost
from ..run import check, run
from .results import (
    CURVES_FILE,
    RESULTS_FILE,
    RUNS_FOLDER,
    append_result,
    columns,
    predictive_columns,
    read_rows,
    write_curves,
    write_results,
)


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
        """The run's ``KEY=VALUE`` overrides of the base config, the seed last."""
        return [f"{key}={value}" for key, value in self.values] + [f"seed={self.seed}"]


def parse_grid(items: Sequence[str]) -> list[tuple[str, list[str]]]:
    """``KEY=V1,V2,...`` arguments to (key, values), in order.

    Parameters
    ----------
    items : sequence of str
        The ``--grid`` arguments.

    Returns
    -------
    list of (str, list of str)

    Raises
    ------
    ConfigError
        If an item has no ``=``, no value, a repeated value, or a key given twice, or sweeps ``seed``.
    """
    grid: list[tuple[str, list[str]]] = []
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--grid {item!r}: expected KEY=V1,V2,..., e.g. detector.pfa=1e-3,1e-4")
        values = [v.strip() for v in _split_values(text)]
        if key == "seed":
            raise ConfigError(f"--grid {item!r}: the seed is swept with --seeds N")
        if any(not v for v in values):
            raise ConfigError(f"--grid {item!r}: an empty value; expected KEY=V1,V2,...")
        # as YAML reads them, numbers as numbers: 1e-3 and 0.001 are one value, and so are 1 and 1.0
        parsed = [json.dumps(_as_numbers(override_value(v, key)), sort_keys=True, default=str) for v in values]
        if len(set(parsed)) != len(parsed):
            raise ConfigError(f"--grid {item!r}: a value is given twice")
        if key in dict(grid):
            raise ConfigError(f"--grid {key}: given twice; give all its values in one --grid")
        grid.append((key, values))
    return grid


def _as_numbers(value: Any) -> Any:
    """``value`` with its integers as floats, at any depth (a bool stays a bool)."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return float(value)
    if isinstance(value, list):
        return [_as_numbers(v) for v in value]
    if isinstance(value, dict):
        return {k: _as_numbers(v) for k, v in value.items()}
    return value


def plan_runs(grid: Sequence[tuple[str, Sequence[str]]], seeds: Sequence[int]) -> list[RunSpec]:
    """The Cartesian product of the grid's values, each with every seed.

    Parameters
    ----------
    grid : sequence of (str, sequence of str)
        As :func:`parse_grid` returns it.
    seeds : sequence of int

    Returns
    -------
    list of RunSpec
        In the order of the product, the seeds innermost.
    """
    keys = [key for key, _ in grid]
    runs, seen = [], {}
    for combination in itertools.product(*(values for _, values in grid)):
        for seed in seeds:
            pairs = tuple(zip(keys, combination))
            run_id = ",".join([*(f"{k}={v}" for k, v in pairs), f"seed={seed}"])
            safe = _safe_name(run_id)
            if safe in seen:
                raise ConfigError(f"--grid: runs {seen[safe]} and {run_id} would share the folder {safe}")
            seen[safe] = run_id
            runs.append(RunSpec(safe, pairs, seed))
    return runs


def execute_run(config: RawConfig, spec: RunSpec, folder: str) -> dict[str, Any]:
    """Run one configuration of the sweep into ``folder`` with :func:`radarmap.run`.

    Runs in a Dask worker. An error of the run is recorded in the row, never raised.

    Parameters
    ----------
    config : RawConfig
        The sweep's base config.
    spec : RunSpec
    folder : str
        The run's output folder.

    Returns
    -------
    dict
        The run's row for ``results.csv``.
    """
    os.environ.setdefault("RADARMAP_PROGRESS", "0")
    row = _row(spec)
    try:
        # the sweep owns the folder: a checkpoint there is an earlier attempt's (one stopped at
        # the memory limit), which the sweep runs again from the start rather than resume
        (Path(folder) / CHECKPOINT_FILE).unlink(missing_ok=True)
        report = run(config, overrides=spec.overrides, out=folder)
        if report.truth is not None:
            write_curves(Path(folder) / CURVES_FILE, curves(report.occupancy_map, report.truth))
        row.update(report.record["metrics"] or {})
        row.update(predictive_columns(report.record.get("predictive_score")))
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

    Parameters
    ----------
    config : RawConfig
        The base config.
    grid : sequence of (str, sequence of str)
        As :func:`parse_grid` returns it.
    seeds : sequence of int
        Every configuration runs once with each.
    out : Path
        The sweep's folder: ``results.csv`` and ``runs/``.
    scheduler : str or None
        A Dask scheduler's address; None starts a local cluster.
    workers : int
        The local cluster's worker processes, one thread each.
    say : callable
        Where progress lines go.

    Returns
    -------
    SweepReport

    Raises
    ------
    MissingExtra
        If dask or distributed is not installed.
    ConfigError
        If a run's configuration is bad, or ``results.csv`` holds another sweep's columns.
    DataError
        If the scheduler cannot be reached.
    """
    Client, LocalCluster, as_completed = _dask()
    out = Path(out).resolve()          # the workers' own working directories are not ours
    runs = plan_runs(grid, seeds)
    host = PluginHost()
    planned = {}
    for spec in runs:
        try:
            planned[spec.run_id] = check(config, overrides=spec.overrides, out=out / RUNS_FOLDER / spec.run_id,
                                         host=host)
        except ConfigError as exc:
            raise ConfigError(f"run {spec.run_id}: {exc}") from None
    header = columns([key for key, _ in grid])
    results = out / RESULTS_FILE
    earlier = read_rows(results, header)
    done = {run_id: row for run_id, row in earlier.items() if row["status"] == "ok"}
    stale = [spec.run_id for spec in runs if spec.run_id in done
             and not _same_config(out / done[spec.run_id]["folder"] / "run.json", planned[spec.run_id])]
    if stale:
        say(f"sweep     {len(stale)} runs done before with another configuration (the base config changed?): "
            "running them again")
    todo = [spec for spec in runs if spec.run_id not in done or spec.run_id in stale]
    out.mkdir(parents=True, exist_ok=True)
    # rows of runs this plan does not hold (fewer seeds or values than before) are kept
    kept = [done[spec.run_id] for spec in runs if spec.run_id in done and spec.run_id not in stale]
    kept += [row for run_id, row in earlier.items() if run_id not in planned]          # failed ones too
    write_results(results, header, kept)
    report = SweepReport(planned=len(runs), skipped=len(runs) - len(todo), ok=0, failed=0, results=results)
    token = uuid.uuid4().hex[:12]      # this sweep's tasks, not another's on a shared scheduler
    if report.skipped:
        say(f"sweep     {report.skipped} of {len(runs)} runs already done in {results}; running the other {len(todo)}")
    if not todo:
        return report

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
                                 key=f"radarmap-run-{token}-{spec.run_id}", pure=False): spec for spec in todo}
        for finished, future in enumerate(as_completed(futures), start=1):
            spec = futures[future]
            try:
                row = future.result()
            except Exception as exc:  # the worker died or the task could not run
                row = _row(spec, error=f"{type(exc).__name__}: {exc}")
            append_result(results, header, row)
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


def _dask() -> tuple[Any, Any, Any]:
    """``dask.distributed``'s ``Client``, ``LocalCluster`` and ``as_completed``."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as exc:
        raise MissingExtra("radarmap sweep", "dask", "dask") from exc
    return Client, LocalCluster, as_completed


def _row(spec: RunSpec, error: str = "") -> dict[str, Any]:
    """A failed run's row; a run that succeeds updates it."""
    return {"run": spec.run_id, "status": "failed", "error": error, "seed": spec.seed, **dict(spec.values),
            "folder": f"{RUNS_FOLDER}/{spec.run_id}"}


def _split_values(text: str) -> list[str]:
    """``V1,V2,...`` at the commas outside brackets, braces and quotes (a value may be a list)."""
    values, depth, quote, start = [], 0, None, 0
    for i, char in enumerate(text):
        if quote is not None:
            quote = None if char == quote else quote
        elif char in "\"'":
            quote = char
        elif char in "[{":
            depth += 1
        elif char in "]}":
            depth -= 1
        elif char == "," and depth == 0:
            values.append(text[start:i])
            start = i + 1
    values.append(text[start:])
    return values


#: A run's folder name at most (file systems take 255 bytes; the staging and aside names add some).
MAX_FOLDER_NAME = 200


def _safe_name(run_id: str) -> str:
    """A run id usable as a folder name everywhere: other characters become ``_``, and then a
    short hash of the id is added, so that two ids never give one name; a name longer than
    :data:`MAX_FOLDER_NAME` is cut there, before its hash."""
    safe = re.sub(r"[^A-Za-z0-9._=,+-]", "_", run_id)
    if safe == run_id and len(safe) <= MAX_FOLDER_NAME:
        return safe
    digest = hashlib.sha256(run_id.encode()).hexdigest()[:8]
    return f"{safe[:MAX_FOLDER_NAME - len(digest) - 1]},{digest}"


def _same_config(record: Path, effective: dict[str, Any]) -> bool:
    """Whether the run recorded in ``record`` (its run.json) had the ``effective`` configuration
    (where its outputs went aside)."""
    try:
        recorded = json.loads(record.read_text(encoding="utf-8"))["config"]
    except (OSError, ValueError, KeyError):
        return False
    planned = json.loads(json.dumps(effective, default=str))
    for config in (recorded, planned):
        config.get("output", {}).pop("dir", None)
    if "predictive_warm_up_scans" not in recorded.get("output", {}):
        # recorded before run.json held it: not compared
        planned.get("output", {}).pop("predictive_warm_up_scans", None)
    return recorded == planned


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min"
