"""``radarmap.run()``: the one path from a config to a finished run folder.

The command line (``radarmap run``), the sweep, the examples and the tests all run configs
through :func:`run`; :func:`radarmap.create` builds single components. Outputs are staged in
a temporary folder and moved into place only when every exporter has succeeded, so a failed
run leaves the output folder as it was.
"""

from __future__ import annotations

import copy
import json
import math
import platform
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from .checkpoint import (
    CHECKPOINT_FILE,
    SLOTS,
    Checkpoint,
    component_state,
    read_checkpoint,
    restore,
    write_checkpoint,
)
from .components import CannotResume, Commits, HasGroundTruth, LiveSource, NamesOutputs, Reports, SkipsBadScans
from .config import RawConfig, apply_overrides, load_config, locate_config
from .errors import ConfigError, DataError, MemoryLimitError, PluginError, RadarmapError
from .grid import GridSpec, peak_resident_bytes
from .files import atomic_write, check_writable_folder, staging_directory
from .mapio import move_truth
from .metrics import evaluate
from .pipeline import Assembly, build_pipeline
from .trajectory import write_tum
from .plugin_manager import PluginHost, own_distribution
from .se2 import compose
from .types import GroundTruth, OccupancyMap

ConfigLike = str | Path | Mapping[str, Any] | RawConfig | None


def read_config(config: ConfigLike, overrides: Iterable[str] = (), *, base_dir: str | Path | None = None) -> RawConfig:
    """Read a config and apply ``KEY=VALUE`` overrides.

    Parameters
    ----------
    config : str, Path, mapping, RawConfig or None
        A YAML file, a packaged config's name (``default``, ``oxford``, ...), a mapping as a
        YAML file would give it, or None for the packaged ``default``.
    overrides : iterable of str
        ``KEY=VALUE`` items as ``--set`` takes them (``detector.pfa=1e-4``).
    base_dir : str or Path or None
        For a mapping: the folder its relative paths are relative to (default: the working
        directory). A file's paths are relative to its own folder
        (:func:`radarmap.config.base_for`).

    Returns
    -------
    RawConfig

    Raises
    ------
    ConfigError
    """
    if isinstance(config, RawConfig):
        raw = config
    elif isinstance(config, Mapping):
        raw = RawConfig(dict(config), Path(base_dir if base_dir is not None else ".").resolve(), "<mapping>")
    elif config is None or isinstance(config, (str, Path)):
        raw = load_config(locate_config(config))
    else:
        raise ConfigError(f"config: expected a file, a packaged config's name or a mapping, got {config!r}")
    return apply_overrides(raw, overrides)


def check(config: ConfigLike = None, *, overrides: Iterable[str] = (), out: str | Path | None = None,
          base_dir: str | Path | None = None, host: PluginHost | None = None) -> dict[str, Any]:
    """Validate a config completely and build every component, reading no data.

    Parameters
    ----------
    config, overrides, out, base_dir, host
        As for :func:`run`.

    Returns
    -------
    dict
        The effective configuration, every default filled in (what ``run.json`` records).

    Raises
    ------
    ConfigError, PluginError
    """
    raw = read_config(config, overrides, base_dir=base_dir)
    assembly = build_pipeline(raw, host=host, output_dir=out)
    check_output_names(assembly)
    return assembly.effective_config


def run(config: ConfigLike = None, *, overrides: Iterable[str] = (), out: str | Path | None = None,
        base_dir: str | Path | None = None, host: PluginHost | None = None, observers: Iterable[Any] = (),
        checkpoint_every: int | None = None, resume: str | Path | Checkpoint | None = None) -> RunReport:
    """Run a config into a folder: the map files, the metrics, ``trajectory.tum`` and ``run.json``.

    Parameters
    ----------
    config : str, Path, mapping, RawConfig or None
        See :func:`read_config`; None runs the packaged ``default`` config.
    overrides : iterable of str
        ``KEY=VALUE`` overrides (``--set``).
    out : str or Path or None
        The output folder; None uses the config's ``output.dir``.
    base_dir : str or Path or None
        For a mapping config, the folder its relative paths are relative to.
    host : PluginHost or None
        The plugins; None loads the installed ones.
    observers : iterable
        Further observers for this run (objects with ``run_started``, ``scan_done`` and
        ``run_finished``, see :class:`radarmap.components.Observer`), after the config's.
    checkpoint_every : int or None
        Save the run's complete state to ``OUT/checkpoint.npz`` every this many scans.
    resume : str, Path, Checkpoint or None
        Continue the interrupted run whose output folder this is (or from this checkpoint,
        read with :func:`radarmap.checkpoint.read_checkpoint`), with the configuration saved
        in it; give no ``config``, and no ``overrides`` but ``grid.max_memory_gb`` (a run
        stopped at its memory limit may go on with a higher one).

    Returns
    -------
    RunReport
        The ``run.json`` record, the map, the files written and the ground truth, if any.

    Raises
    ------
    ConfigError, DataError, PluginError
    MemoryLimitError
        The map would take the process above ``grid.max_memory_gb``: the run stopped after its
        last complete scan and left a checkpoint in the output folder.

    Examples
    --------
    >>> report = radarmap.run("default", overrides=["source.max_scans=5"], out="out/quick")
    >>> report.record["metrics"]["roc_auc"]
    """
    if checkpoint_every is not None and checkpoint_every < 1:
        raise ConfigError(f"checkpoint_every: must be a positive number of scans, got {checkpoint_every}")
    checkpoint = None
    if resume is not None:
        overrides = list(overrides)
        if config is not None or any(o.partition("=")[0].strip() != RESUMABLE_OVERRIDE for o in overrides):
            raise ConfigError("resume: continues a run with the configuration saved in its checkpoint; "
                              f"give no config and no overrides but {RESUMABLE_OVERRIDE}")
        if isinstance(resume, Checkpoint):
            if out is None:
                raise ConfigError("resume: a Checkpoint object needs out, the folder to write into")
            checkpoint = resume
        else:
            checkpoint = read_checkpoint(Path(resume) / CHECKPOINT_FILE)
            out = out if out is not None else resume
        raw, config_file = apply_overrides(checkpoint.config, overrides), checkpoint.config_file
    else:
        raw = read_config(config, overrides, base_dir=base_dir)
        config_file = None if raw.path is None else str(raw.path)
    assembly = build_pipeline(raw, host=host, output_dir=out, observers=observers)
    check_output_names(assembly)
    check_writable_folder(assembly.output_dir, "output.dir")
    return execute(assembly, config_file=config_file, config=raw, checkpoint_every=checkpoint_every,
                   resume=checkpoint)


RUN_FILE = "run.json"
#: The run's poses, one per scan at mid-revolution, in TUM format (evo reads it).
TRAJECTORY_FILE = "trajectory.tum"
#: What the run itself writes into its output folder, beside the exporters' files.
RESERVED_OUTPUTS = (RUN_FILE, TRAJECTORY_FILE, CHECKPOINT_FILE)


def check_output_names(assembly: Assembly) -> None:
    """Refuse, before any scan is read, an exporter or observer (a recording) that would write a
    file the run writes or another one writes (of those that name their outputs:
    :class:`NamesOutputs`; the other exporters are checked as they export).

    Raises
    ------
    ConfigError
    """
    writers: dict[str, str] = {}
    for key, components in (("output.exporters", assembly.exporters), ("observers", assembly.pipeline.observers)):
        for component in components:
            if not isinstance(component, NamesOutputs):
                continue
            what = f"{'exporter' if key == 'output.exporters' else 'observer'} {component.name!r}"
            for name in dict.fromkeys(component.output_names()):
                if name in RESERVED_OUTPUTS or name in writers:
                    raise _collision(key, component.name, name, writers.get(name))
                writers[name] = what


def _collision(key: str, component: str, name: str, other: str | None) -> ConfigError:
    return ConfigError(f"{key}: {component!r} writes {name}, which {other or 'the run'} writes too; give it "
                       "another file name")


#: The one setting a resumed run may change: how much memory the map may take.
RESUMABLE_OVERRIDE = "grid.max_memory_gb"
#: the errors of at most this many skipped scans are listed in run.json (all are counted)
MAX_SKIPPED_LISTED = 20


@dataclass(frozen=True)
class RunReport:
    """The outcome of :func:`run`: what the run recorded, the map, and the files it wrote.

    Attributes
    ----------
    record : dict
        What ``run.json`` holds.
    occupancy_map : OccupancyMap
    outputs : list of Path
        Files written, in the output folder.
    truth : GroundTruth or None
        The source's ground truth on the map's grid, where it has one (the metrics' reference).
    """

    record: dict[str, Any]
    occupancy_map: OccupancyMap
    outputs: list[Path]
    truth: GroundTruth | None = None


def _clean(value: Any) -> Any:
    """Make a value JSON-safe: NaN and infinities become None, numpy scalars plain numbers."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _footprint(spec: GridSpec, frame: np.ndarray) -> GridSpec:
    """The grid of ``spec``'s resolution that covers ``spec`` seen from ``frame`` (a cell more
    on every side)."""
    x0, x1, y0, y1 = spec.extent_m()
    corners = compose(frame, np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x0, y1, 0.0], [x1, y1, 0.0]]))[:, :2]
    low, high = corners.min(axis=0) - spec.resolution_m, corners.max(axis=0) + spec.resolution_m
    return GridSpec(resolution_m=spec.resolution_m, size_m=tuple(float(v) for v in high - low),
                    origin_m=tuple(float(v) for v in low))


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def execute(assembly: Assembly, *, config_file: str | None = None, config: RawConfig | None = None,
            checkpoint_every: int | None = None, resume: Checkpoint | None = None) -> RunReport:
    """Run the pipeline over every scan, then write the map, the metrics and ``run.json``.

    Parameters
    ----------
    assembly : Assembly
    config_file : str or None
        Where the configuration came from, for the record.
    config : RawConfig or None
        The configuration the assembly was built from; needed to write checkpoints.
    checkpoint_every : int or None
        Save ``checkpoint.npz`` in the output folder every this many scans (removed when the
        run completes).
    resume : Checkpoint or None
        Continue from this checkpoint; the assembly must be built from its configuration.

    Raises
    ------
    DataError
        If the source yields no scan, or a scan is bad; if the output folder holds the
        checkpoint of an interrupted run and this run is not its resumption (from that file).
    PluginError
        If a component or exporter fails.
    """
    holders = [observer for observer in assembly.pipeline.observers if isinstance(observer, Commits)]
    for observer in holders:
        observer.hold()
    ok = False
    try:
        report = _execute(assembly, config_file=config_file, config=config, checkpoint_every=checkpoint_every,
                          resume=resume)
        ok = True
        return report
    finally:
        for observer in holders:
            observer.commit(ok)


def _execute(assembly: Assembly, *, config_file: str | None, config: RawConfig | None,
             checkpoint_every: int | None, resume: Checkpoint | None) -> RunReport:
    pipeline = assembly.pipeline
    started = _now()
    checkpoint_path = assembly.output_dir / CHECKPOINT_FILE
    if checkpoint_every is not None and config is None:
        raise ValueError("execute: checkpoints need the configuration the assembly was built from")
    if checkpoint_path.exists() and not (resume is not None and resume.path is not None
                                         and resume.path.exists() and resume.path.samefile(checkpoint_path)):
        # a run into this folder, other than this checkpoint's resumption, would overwrite that
        # state, or leave it to be resumed later over this run's outputs
        raise DataError(f"{assembly.output_dir}: holds {CHECKPOINT_FILE}, the state of an interrupted run; go "
                        f"on with it (radarmap run --resume {assembly.output_dir}), or remove the file to "
                        "start afresh there")

    refusals = [c.resume_refusal() for c in pipeline.components().values() if isinstance(c, CannotResume)]
    if checkpoint_every is not None and refusals:
        raise ConfigError(f"checkpoint_every: {refusals[0]}; run without checkpoints")

    def save_checkpoint(step) -> None:
        if pipeline.summary.scans_processed % checkpoint_every == 0:
            assembly.output_dir.mkdir(parents=True, exist_ok=True)
            write_checkpoint(checkpoint_path, pipeline, config, config_file)

    skip = 0
    if resume is not None:
        restore(pipeline, resume)
        skip = 0 if isinstance(pipeline.source, LiveSource) and pipeline.source.live else resume.scans_yielded
    # the states of the components a scan changes before the map grows (the filter grows the
    # map before it changes), to checkpoint as of the start of a scan that hits the memory limit
    starting: dict[str, dict[str, Any]] = {}

    def scan_starting(scan) -> None:
        starting.update({slot: copy.deepcopy(component_state(getattr(pipeline, slot))) for slot in SLOTS
                         if slot != "filter"})

    def stop_at_the_limit(exc: MemoryLimitError, during_scan: bool) -> RadarmapError:
        if refusals:
            return DataError(f"{exc}. Stopped after {pipeline.summary.scans_processed} scans without a checkpoint "
                             f"({refusals[0]}): run it again with a higher {RESUMABLE_OVERRIDE}")
        assembly.output_dir.mkdir(parents=True, exist_ok=True)
        if during_scan:
            write_checkpoint(checkpoint_path, pipeline, config, config_file,
                             scans_yielded=pipeline.source.n_scans_yielded - 1, states=starting)
        else:
            write_checkpoint(checkpoint_path, pipeline, config, config_file)
        return MemoryLimitError(f"{exc}. Stopped after {pipeline.summary.scans_processed} scans with a "
                                f"checkpoint: radarmap run --resume {assembly.output_dir} "
                                f"--set {RESUMABLE_OVERRIDE}=N goes on")

    if config is not None:
        pipeline.scan_starting = scan_starting
    try:
        summary = pipeline.run(resume=None if resume is None else resume.summary, skip_scans=skip,
                               last_skipped=None if resume is None else resume.last_scan,
                               after_step=save_checkpoint if checkpoint_every is not None else None)
    except MemoryLimitError as exc:
        if config is None:
            raise
        raise stop_at_the_limit(exc, during_scan=True) from None
    finally:
        pipeline.scan_starting = None
    if summary.scans_processed == 0:
        raise DataError(f"source {getattr(pipeline.source, 'name', '')!r} yielded no scans; nothing to map")
    peak_mapping = peak_resident_bytes()
    try:
        occupancy_map = pipeline.filter.map()
    except MemoryLimitError as exc:
        if config is None:
            raise
        raise stop_at_the_limit(exc, during_scan=False) from None
    truth = None
    if isinstance(pipeline.source, HasGroundTruth):
        frame = pipeline.frame_in_source
        if frame is None:
            truth = pipeline.source.ground_truth(occupancy_map.spec)
        else:
            # the odometry's map frame is its first scan's: the truth, taken over the map's
            # footprint in the source's frame, is moved into it
            around = pipeline.source.ground_truth(_footprint(occupancy_map.spec, frame))
            truth = None if around is None else move_truth(around, frame, occupancy_map.spec)
    metrics = evaluate(occupancy_map, truth) if truth is not None else None

    skipped = list(pipeline.source.skipped_scans) if isinstance(pipeline.source, SkipsBadScans) else []
    version = own_distribution()[1]
    processed = summary.scans_processed
    record: dict[str, Any] = {
        "radarmap": version,
        "started_utc": started,
        "finished_utc": _now(),
        "config_file": config_file,
        "config": assembly.effective_config,
        "source": pipeline.run_info.source,
        "components": [
            {"slot": slot, "name": entry.name, "class": f"{entry.cls.__module__}.{entry.cls.__qualname__}",
             "plugin": entry.plugin.name, "distribution": entry.plugin.distribution,
             "version": entry.plugin.version}
            for slot, entry in assembly.components.items()
        ],
        "plugins": [{"plugin": p.name, "distribution": p.distribution, "version": p.version}
                    for p in assembly.host.plugins()],
        "environment": {"python": platform.python_version(), "numpy": np.__version__,
                        "platform": platform.platform(),
                        # the threads the compiled kernels ran on (``threads`` capped at numba's)
                        "threads": pipeline.threads_used},
        "resumed_after_scans": None if resume is None else resume.scans_yielded,
        "scans": {"yielded": summary.scans_yielded, "processed": processed, "skipped": len(skipped),
                  "skipped_errors": skipped[:MAX_SKIPPED_LISTED],
                  # at a time an earlier scan has: mapped, but not a pose of trajectory.tum
                  "repeated_times": pipeline.trajectory.repeated_times},
        "timings_s": {stage: round(seconds, 6) for stage, seconds in summary.timings_s.items()},
        "timings_ms_per_scan": {stage: round(1e3 * seconds / processed, 3)
                                for stage, seconds in summary.timings_s.items()},
        "wall_time_s": round(summary.wall_time_s, 6),
        "scans_per_second": round(processed / summary.wall_time_s, 3) if summary.wall_time_s > 0 else None,
        # a live source's scans: from the arrival of the last azimuth to the end of the filter update
        "latency_s": pipeline.latencies.summary(),
        "detections": summary.detections,
        "cell_updates": summary.cell_updates,
        "bins_inside_grid": summary.bins_inside_grid,
        "bins_outside_grid": summary.bins_outside_grid,
        "map": {
            "shape": list(occupancy_map.spec.shape),
            "resolution_m": occupancy_map.spec.resolution_m,
            "origin_m": list(occupancy_map.spec.origin_m),
            "cells_observed": int(np.count_nonzero(occupancy_map.observations)),
            "variance_meaning": occupancy_map.variance_meaning,
            "storage": pipeline.store.report(),
            # where the odometry's map frame lies in the source's (its ground truth's); null: the same
            "frame_in_source": (None if pipeline.frame_in_source is None
                                else [float(v) for v in pipeline.frame_in_source]),
        },
        "memory": {"peak_resident_bytes_mapping": peak_mapping, "peak_resident_bytes": None},
        "metrics": metrics,
        # how well the map before each scan predicted its decisions (method.md 12): no truth needed
        "predictive_score": pipeline.score.summary(),
        "reports": {key: component.report() for key, component in pipeline.components().items()
                    if isinstance(component, Reports)},
    }
    out = assembly.output_dir
    outputs: list[Path] = []
    try:
        with staging_directory(out) as stage:
            writers: dict[Path, str] = {}
            for exporter in assembly.exporters:
                try:
                    written = exporter.export(occupancy_map, stage)
                except RadarmapError:
                    raise
                except Exception as exc:
                    entry = assembly.components[f"exporter:{exporter.name}"]
                    raise PluginError(f"{entry.plugin}: exporter {exporter.name!r} failed: "
                                      f"{type(exc).__name__}: {exc}") from exc
                exported: list[Path] = []
                for path in written:
                    # what moves into the output folder: the path's first part inside the stage
                    try:
                        name = Path(path).resolve().relative_to(stage.resolve()).parts[0]
                    except (ValueError, IndexError):
                        raise PluginError(f"exporter {exporter.name!r} reports {path}, which is not inside the "
                                          "folder it was given") from None
                    if name in RESERVED_OUTPUTS or out / name in outputs:
                        # caught before anything moves: the staged files are dropped
                        raise _collision("output.exporters", exporter.name, name, writers.get(out / name))
                    if out / name not in exported:
                        exported.append(out / name)
                outputs.extend(exported)
                writers.update(dict.fromkeys(exported, f"exporter {exporter.name!r}"))
            if len(pipeline.trajectory):
                write_tum(stage / TRAJECTORY_FILE, pipeline.trajectory.trajectory())
                outputs.append(out / TRAJECTORY_FILE)
            outputs.append(out / RUN_FILE)
            record["outputs"] = [p.name for p in outputs]
            # the process's peak so far: the mapping, the map laid out, scoring, the exports
            record["memory"]["peak_resident_bytes"] = peak_resident_bytes()
            text = json.dumps(_clean(record), indent=2, allow_nan=False) + "\n"
            atomic_write(stage / RUN_FILE, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    except OSError as exc:
        raise DataError(f"{out}: cannot write outputs: {exc}") from exc
    if checkpoint_every is not None or resume is not None:
        checkpoint_path.unlink(missing_ok=True)           # the run is complete: nothing to resume
    return RunReport(_clean(record), occupancy_map, outputs, truth)

