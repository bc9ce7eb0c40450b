"""The pipeline: source -> noise model -> detector -> likelihoods -> grid projection -> filter.

A :class:`Pipeline` can be built from component objects directly (tests, notebooks) or from a
configuration by :func:`build_pipeline`, which validates the whole configuration and constructs
every component before any data is read.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .config import COMPONENT_SLOTS, OutputParams, RawConfig, check_top_level
from .errors import ConfigError, DataError, PluginError, RadarmapError
from .projection import project_to_grid
from .plugin_manager import PluginHost
from .registry import ComponentEntry, Registry, construct
from .typecheck import convert, params_from_mapping, to_plain
from .types import BuildContext, GridSpec, Scan, StepResult

STAGES = ("source", "noise_model", "detector", "likelihood", "projection", "filter")


@dataclass
class RunSummary:
    """What a run did.

    Attributes
    ----------
    scans_processed : int
        Scans that updated the map.
    scans_yielded : int
        Scans the source says it yielded.
    timings_s : dict of str to float
        Total wall time per stage.
    wall_time_s : float
        Wall time of the whole loop.
    detections : int
        Detected bins over all scans.
    cell_updates : int
        Cell measurements passed to the filter over all scans.
    bins_inside_grid, bins_outside_grid : int
        Informative bins that fell inside and outside the grid (enlarge ``grid.size_m`` to map more).
    error : str or None
        The message of the error that stopped the run.
    """

    scans_processed: int = 0
    scans_yielded: int = 0
    timings_s: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))
    wall_time_s: float = 0.0
    detections: int = 0
    cell_updates: int = 0
    bins_inside_grid: int = 0
    bins_outside_grid: int = 0
    error: str | None = None


class Pipeline:
    """One mapping run over a source's scans.

    Parameters
    ----------
    source, noise_model, detector, likelihood, filter
        The components (see :mod:`radarmap.hookspecs` for what each provides).
    grid : GridSpec
        The map grid; the filter must have been built for it.
    host : PluginHost or None
        Plugins whose observer hooks are called; None calls none.
    config : mapping
        The effective configuration, passed to observers.
    """

    def __init__(self, source: Any, noise_model: Any, detector: Any, likelihood: Any, filter: Any,
                 grid: GridSpec, *, host: PluginHost | None = None, config: Mapping[str, Any] | None = None) -> None:
        self.source = source
        self.noise_model = noise_model
        self.detector = detector
        self.likelihood = likelihood
        self.filter = filter
        self.grid = grid
        self.host = host
        self.config = dict(config or {})
        self.summary = RunSummary()
        feedback = getattr(likelihood, "feedback", None)
        self._feedback = feedback if callable(feedback) else None

    def steps(self, *, skip_scans: int = 0) -> Iterator[StepResult]:
        """Process the source's scans one by one, yielding each scan's :class:`StepResult`.

        ``skip_scans`` scans are read and passed over first (a resumed run's fast-forward).
        """
        scans = iter(self.source)
        for done in range(skip_scans):
            if self._stage("source", {}, None, next, scans, None) is None:
                raise DataError(f"source {getattr(self.source, 'name', '')!r} yielded {done} scans, but the "
                                f"checkpoint was taken after {skip_scans}; is it the same log?")
        while True:
            timings: dict[str, float] = {}
            scan = self._stage("source", timings, None, next, scans, None)
            if scan is None:
                break
            # whiten: measured power to unit-scale exponential power
            power = self._stage("noise_model", timings, scan, self.noise_model.whiten, scan.power, scan.ranges_m)
            # detect: the decision per bin, with its threshold and noise estimate
            detections = self._stage("detector", timings, scan, self.detector.detect, power)
            # estimate the measurement likelihoods theta_d and theta_fa of every bin
            likelihoods = self._stage("likelihood", timings, scan, self.likelihood.estimate,
                                      power, detections, self.detector)
            # project: at most one measurement per grid cell
            measurements = self._stage("projection", timings, scan, project_to_grid,
                                       scan, detections, likelihoods, self.grid)
            # feedback: an estimator that learns from the map sees its belief before this scan
            if self._feedback is not None:
                self._stage("likelihood", timings, scan, self._feedback, measurements,
                            self.filter.mean_at(measurements.cells))
            # update the occupancy filter
            self._stage("filter", timings, scan, self.filter.update, measurements)

            self._count(detections.mask, measurements)
            step = StepResult(scan, detections, likelihoods, measurements, timings)
            self.notify("radarmap_scan_done", pipeline=self, step=step)
            yield step

    def run(self, *, resume: RunSummary | None = None, skip_scans: int = 0,
            after_step: Callable[[StepResult], None] | None = None) -> RunSummary:
        """Process every scan; return the summary. Observers see the start and the end.

        Parameters
        ----------
        resume : RunSummary or None
            The counters of the run this one continues (a checkpoint's); None starts afresh.
        skip_scans : int
            Source scans to pass over first (see :meth:`steps`).
        after_step : callable or None
            Called with each step once the filter has taken it (checkpointing).
        """
        self.summary = resume if resume is not None else RunSummary()
        earlier_s = self.summary.wall_time_s
        self.notify("radarmap_run_started", pipeline=self, config=self.config)
        start = time.perf_counter()
        try:
            for step in self.steps(skip_scans=skip_scans):
                if after_step is not None:
                    after_step(step)
        except BaseException as exc:
            self.summary.error = str(exc) or type(exc).__name__
            raise
        finally:
            self.summary.wall_time_s = earlier_s + time.perf_counter() - start
            self.summary.scans_yielded = int(getattr(self.source, "n_scans_yielded", self.summary.scans_processed))
            close = getattr(self.source, "close", None)
            if close is not None:
                close()
            self.notify("radarmap_run_finished", pipeline=self, summary=self.summary)
        return self.summary

    def _stage(self, stage: str, timings: dict[str, float], scan: Scan | None,
               function: Callable[..., Any], *args: Any) -> Any:
        start = time.perf_counter()
        try:
            result = function(*args)
        except RadarmapError:
            raise
        except Exception as exc:
            component = getattr(self, stage, None)
            what = f"{stage} {getattr(component, 'name', '')!r}".replace(" ''", "")
            where = f" on {scan.label or f'scan {scan.index}'}" if scan is not None else ""
            raise PluginError(f"{what} failed{where}: {type(exc).__name__}: {exc}") from exc
        elapsed = time.perf_counter() - start
        timings[stage] = timings.get(stage, 0.0) + elapsed
        self.summary.timings_s[stage] = self.summary.timings_s.get(stage, 0.0) + elapsed
        return result

    def _count(self, mask: np.ndarray, measurements: Any) -> None:
        self.summary.scans_processed += 1
        self.summary.detections += int(np.count_nonzero(mask))
        self.summary.cell_updates += len(measurements)
        self.summary.bins_inside_grid += measurements.n_bins_inside
        self.summary.bins_outside_grid += measurements.n_bins_outside

    def notify(self, hook_name: str, **kwargs: Any) -> None:
        """Call an observer hook; an observer that raises stops the run with its plugin named."""
        if self.host is None:
            return
        for impl in reversed(getattr(self.host.pm.hook, hook_name).get_hookimpls()):
            try:
                impl.function(**{name: kwargs[name] for name in impl.argnames})
            except Exception as exc:
                raise PluginError(f"{self.host.plugin_of(impl.plugin_name)}: observer {hook_name} raised "
                                  f"{type(exc).__name__}: {exc}") from exc


@dataclass
class Assembly:
    """A pipeline built from a configuration, with everything a run needs around it.

    Attributes
    ----------
    pipeline : Pipeline
    exporters : list
        Exporter objects, in config order.
    output_dir : Path
    effective_config : dict
        The configuration with every default filled in.
    components : dict of str to ComponentEntry
        The registry entry of each slot's component (``exporter:NAME`` for exporters).
    host : PluginHost
    """

    pipeline: Pipeline
    exporters: list[Any]
    output_dir: Path
    effective_config: dict[str, Any]
    components: dict[str, ComponentEntry]
    host: PluginHost


def build_pipeline(config: RawConfig, *, host: PluginHost | None = None,
                   output_dir: str | Path | None = None) -> Assembly:
    """Validate ``config`` completely and construct every component. Reads no scan data.

    Parameters
    ----------
    config : RawConfig
        As returned by :func:`radarmap.config.load_config` (and ``apply_overrides``).
    host : PluginHost or None
        The plugins to use; None loads them (entry points as the environment says).
    output_dir : str or Path or None
        Overrides ``output.dir``.

    Raises
    ------
    ConfigError, PluginError
    """
    data = config.data
    check_top_level(data, config.origin)
    host = host or PluginHost()
    seed = convert(data.get("seed", 0), int, "seed", None)
    if seed < 0:
        raise ConfigError(f"seed: must be a non-negative integer, got {seed}")
    grid = params_from_mapping(GridSpec, _section(data, "grid"), "grid")
    output = params_from_mapping(OutputParams, _section(data, "output"), "output")

    # one random stream per slot, in a fixed order, so adding a component shifts no other's numbers
    seeds = np.random.SeedSequence(seed).spawn(len(COMPONENT_SLOTS) + 1)
    parts: dict[str, Any] = {}
    entries: dict[str, ComponentEntry] = {}
    effective: dict[str, Any] = {"seed": seed}
    for slot, seed in zip(COMPONENT_SLOTS, seeds):
        registry = Registry(slot, host)
        entry, params = registry.params(data[slot], slot, base_dir=config.base_dir)
        context = BuildContext(grid=grid, rng=np.random.default_rng(seed))
        parts[slot] = construct(entry, params, slot, context)
        entries[slot] = entry
        effective[slot] = {"type": entry.name, **to_plain(params)}

    exporter_registry = Registry("exporter", host)
    exporter_seeds = seeds[-1].spawn(max(1, len(output.exporters)))
    exporters, exporter_sections = [], []
    for i, (section, seed) in enumerate(zip(output.exporters, exporter_seeds)):
        where = f"output.exporters[{i}]"
        entry, params = exporter_registry.params(section, where, base_dir=config.base_dir)
        if f"exporter:{entry.name}" in entries:
            raise ConfigError(f"{where}: exporter {entry.name!r} is listed twice")
        exporters.append(construct(entry, params, where, BuildContext(grid=grid, rng=np.random.default_rng(seed))))
        entries[f"exporter:{entry.name}"] = entry
        exporter_sections.append({"type": entry.name, **to_plain(params)})

    out = Path(output_dir if output_dir is not None else output.dir)
    effective["grid"] = to_plain(grid)
    effective["output"] = {"dir": str(out), "exporters": exporter_sections}
    pipeline = Pipeline(grid=grid, host=host, config=effective, **parts)
    # components that depend on one another check the pairing now, before any data is read
    for slot in COMPONENT_SLOTS:
        validate = getattr(parts[slot], "validate", None)
        if callable(validate):
            validate(pipeline)
    return Assembly(pipeline, exporters, out, effective, entries, host)


def _section(data: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    section = data.get(key) or {}
    if not isinstance(section, Mapping):
        raise ConfigError(f"{key}: expected a mapping, got {section!r}")
    return section

