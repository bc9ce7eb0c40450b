"""Running an assembled pipeline into an output folder: map files, metrics and ``run.json``.

Outputs are staged in a temporary folder and moved into place only when every exporter has
succeeded, so a failed run leaves the output folder as it was.
"""

from __future__ import annotations

import json
import math
import platform
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from .checkpoint import CHECKPOINT_FILE, Checkpoint, restore, write_checkpoint
from .config import RawConfig
from .errors import DataError, PluginError, RadarmapError
from .files import atomic_write, staging_directory
from .metrics import evaluate
from .pipeline import STAGES, Assembly
from .plugin_manager import own_distribution
from .types import GroundTruth, OccupancyMap

RUN_FILE = "run.json"
#: the errors of at most this many skipped scans are listed in run.json (all are counted)
MAX_SKIPPED_LISTED = 20


@dataclass(frozen=True)
class RunReport:
    """The outcome of :func:`execute`.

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
        If the source yields no scan, or a scan is bad.
    PluginError
        If a component or exporter fails.
    """
    pipeline = assembly.pipeline
    started = _now()
    checkpoint_path = assembly.output_dir / CHECKPOINT_FILE
    if checkpoint_every is not None and config is None:
        raise ValueError("execute: checkpoints need the configuration the assembly was built from")

    def save_checkpoint(step) -> None:
        if pipeline.summary.scans_processed % checkpoint_every == 0:
            assembly.output_dir.mkdir(parents=True, exist_ok=True)
            write_checkpoint(checkpoint_path, pipeline, config, config_file)

    skip = 0
    if resume is not None:
        restore(pipeline, resume)
        skip = 0 if getattr(pipeline.source, "live", False) else resume.scans_yielded
    summary = pipeline.run(resume=None if resume is None else resume.summary, skip_scans=skip,
                           after_step=save_checkpoint if checkpoint_every is not None else None)
    if summary.scans_processed == 0:
        raise DataError(f"source {getattr(pipeline.source, 'name', '')!r} yielded no scans; nothing to map")
    occupancy_map = pipeline.filter.map()
    truth_fn = getattr(pipeline.source, "ground_truth", None)
    truth = truth_fn(pipeline.grid) if truth_fn is not None else None
    metrics = evaluate(occupancy_map, truth) if truth is not None else None

    skipped = list(getattr(pipeline.source, "skipped_scans", []))
    version = own_distribution()[1]
    processed = summary.scans_processed
    record: dict[str, Any] = {
        "radarmap": version,
        "started_utc": started,
        "finished_utc": _now(),
        "config_file": config_file,
        "config": assembly.effective_config,
        "source": _describe(pipeline.source),
        "components": [
            {"slot": slot, "name": entry.name, "class": f"{entry.cls.__module__}.{entry.cls.__qualname__}",
             "plugin": entry.plugin.name, "distribution": entry.plugin.distribution,
             "version": entry.plugin.version}
            for slot, entry in assembly.components.items()
        ],
        "plugins": [{"plugin": p.name, "distribution": p.distribution, "version": p.version}
                    for p in assembly.host.plugins()],
        "environment": {"python": platform.python_version(), "numpy": np.__version__,
                        "platform": platform.platform()},
        "resumed_after_scans": None if resume is None else resume.scans_yielded,
        "scans": {"yielded": summary.scans_yielded, "processed": processed, "skipped": len(skipped),
                  "skipped_errors": skipped[:MAX_SKIPPED_LISTED]},
        "timings_s": {stage: round(summary.timings_s.get(stage, 0.0), 6) for stage in STAGES},
        "timings_ms_per_scan": {stage: round(1e3 * summary.timings_s.get(stage, 0.0) / processed, 3)
                                for stage in STAGES},
        "wall_time_s": round(summary.wall_time_s, 6),
        "scans_per_second": round(processed / summary.wall_time_s, 3) if summary.wall_time_s > 0 else None,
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
        },
        "metrics": metrics,
        "reports": {slot: component.report() for slot in ("source", "noise_model", "detector", "likelihood", "filter")
                    if callable(getattr(component := getattr(pipeline, slot), "report", None))},
    }
    out = assembly.output_dir
    outputs: list[Path] = []
    try:
        with staging_directory(out) as stage:
            for exporter in assembly.exporters:
                try:
                    written = exporter.export(occupancy_map, stage)
                except RadarmapError:
                    raise
                except Exception as exc:
                    entry = assembly.components[f"exporter:{exporter.name}"]
                    raise PluginError(f"{entry.plugin}: exporter {exporter.name!r} failed: "
                                      f"{type(exc).__name__}: {exc}") from exc
                outputs.extend(out / Path(p).name for p in written)
            outputs.append(out / RUN_FILE)
            record["outputs"] = [p.name for p in outputs]
            text = json.dumps(_clean(record), indent=2, allow_nan=False) + "\n"
            atomic_write(stage / RUN_FILE, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    except OSError as exc:
        raise DataError(f"{out}: cannot write outputs: {exc}") from exc
    if checkpoint_every is not None or resume is not None:
        checkpoint_path.unlink(missing_ok=True)           # the run is complete: nothing to resume
    return RunReport(_clean(record), occupancy_map, outputs, truth)


def _describe(source: Any) -> str:
    describe = getattr(source, "describe", None)
    return describe() if describe is not None else str(getattr(source, "name", type(source).__name__))
