"""The pipeline: source -> odometry -> noise model -> detector -> likelihoods -> grid projection -> filter.

A :class:`Pipeline` can be built from component objects directly (tests, notebooks) or from a
configuration by :func:`build_pipeline`, which validates the whole configuration and constructs
every component (one per kind of :mod:`radarmap.kinds`) before any data is read.
"""

from __future__ import annotations

import contextlib
import copy
import math
import time
from array import array
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numba
import numpy as np

from .components import Closes, CountsScans, Describes, LearnsFromMap, Validates
from .config import OutputParams, RawConfig, check_top_level
from .errors import ConfigError, DataError, MemoryLimitError, ParameterError, PluginError, RadarmapError
from .kinds import LISTS, SINGLE, Kind, component_rng
from .plugin_manager import PluginHost
from .predictive import WARM_UP_SCANS, PredictiveScore
from .projection import project_to_grid
from .registry import ComponentEntry, Registry, construct
from .typecheck import convert, params_from_mapping, to_plain
from .grid import BlockStore, GridSpec
from .se2 import compose, inverse
from .trajectory import TrajectoryRecorder, reference_pose
from .types import BuildContext, RunInfo, RunSummary, Scan, StepResult

#: The events observers are told of, in the order a run calls them, and the name of the
#: argument (besides ``info``) that the event's hook ``radarmap_<event>`` receives.
OBSERVER_ARGUMENTS = {"run_started": "info", "scan_done": "step", "run_finished": "summary"}
#: Latencies kept for their median (70 hours of a radar at 4 Hz); the count and maximum cover all.
MAX_LATENCIES = 1_000_000


class Latencies:
    """The latencies of a run's scans (see :attr:`radarmap.StepResult.latency_s`), in bounded memory.

    Parameters
    ----------
    keep : int
        Values kept for the median: the latest ``keep`` of them, 8 bytes each.

    Attributes
    ----------
    count : int
        Latencies added.
    max_s, latest_s : float or None
        The largest and the last latency added.
    """

    def __init__(self, keep: int = MAX_LATENCIES) -> None:
        if keep < 1:
            raise ValueError(f"keep: must be at least 1, got {keep}")
        self.keep = keep
        self.count = 0
        self.max_s: float | None = None
        self.latest_s: float | None = None
        self._values = array("d")
        self._oldest = 0            # where the next value goes once ``keep`` are kept

    def add(self, latency_s: float) -> None:
        """Record one scan's latency, in seconds."""
        if len(self._values) < self.keep:
            self._values.append(latency_s)
        else:
            self._values[self._oldest] = latency_s
            self._oldest = (self._oldest + 1) % self.keep
        self.count += 1
        self.latest_s = latency_s
        self.max_s = latency_s if self.max_s is None else max(self.max_s, latency_s)

    @property
    def median_s(self) -> float | None:
        """The median of the latest ``keep`` latencies; None before the first."""
        return float(np.median(np.frombuffer(self._values, dtype=float))) if self.count else None

    def summary(self) -> dict[str, float | int] | None:
        """``{"scans": n, "median": s, "max": s}`` as ``run.json`` records it; None if there is none."""
        if not self.count:
            return None
        return {"scans": self.count, "median": round(self.median_s, 6), "max": round(self.max_s, 6)}

    def state(self) -> dict[str, np.ndarray]:
        """The values kept, oldest first, and the counters, for a checkpoint (NaN for a maximum
        not yet seen)."""
        kept = np.frombuffer(self._values, dtype=float)
        return {"values": np.roll(kept, -self._oldest), "count": np.array(self.count),
                "max_s": np.array(np.nan if self.max_s is None else self.max_s),
                "latest_s": np.array(np.nan if self.latest_s is None else self.latest_s)}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Go back to :meth:`state`'s values (the latest ``keep`` of them)."""
        values = np.asarray(state["values"], dtype=float)[-self.keep:]
        self._values = array("d", values.tolist())
        self._oldest = 0
        self.count = int(state["count"])
        self.max_s, self.latest_s = (None if np.isnan(float(state[k])) else float(state[k])
                                     for k in ("max_s", "latest_s"))


class Pipeline:
    """One mapping run over a source's scans.

    Parameters
    ----------
    source, noise_model, detector, likelihood, filter
        The components (see :mod:`radarmap.components` for what each provides).
    odometry
        Gives each scan its poses (:class:`radarmap.components.Odometry`); None keeps the
        source's.
    store : BlockStore
        The map's cells; the filter must have been built on it (``context.store``).
    host : PluginHost or None
        Plugins whose observer hooks are called; None calls none.
    config : mapping
        The effective configuration, passed to observers.
    observers : iterable
        Observer components (:class:`radarmap.components.Observer`), called after the hooks.
    output_dir : Path or None
        Where the run's outputs go, for the observers.
    threads : int or None
        Threads of the compiled kernels.
    predictive_warm_up_scans : int
        Scans before the next-scan predictive score counts (:mod:`radarmap.predictive`).
    """

    def __init__(self, source: Any, noise_model: Any, detector: Any, likelihood: Any, filter: Any,
                 store: BlockStore, *, host: PluginHost | None = None, config: Mapping[str, Any] | None = None,
                 observers: Iterable[Any] = (), output_dir: Path | None = None, threads: int | None = None,
                 odometry: Any = None, predictive_warm_up_scans: int = WARM_UP_SCANS) -> None:
        self.source = source
        self.odometry = odometry
        self.noise_model = noise_model
        self.detector = detector
        self.likelihood = likelihood
        self.filter = filter
        self.store = store
        self.host = host
        self.config = dict(config or {})
        self.observers = list(observers)
        self._started: list[Any] = []
        self._started_hooks: set[str] = set()
        self._ended_early = False              # a run whose start failed: its end is told to those told of it
        self.output_dir = output_dir
        #: threads of the compiled kernels (None: every core numba may use); results do not depend on it
        self.threads = threads
        self.summary = RunSummary()
        #: the latencies of the scans of the current (or last) iteration of :meth:`steps`, a
        #: resumed run's from its start
        self.latencies = Latencies()
        #: one pose per scan processed, at its reference time (mid-revolution), in the map frame
        self.trajectory = TrajectoryRecorder()
        #: the last two scans read: (the source's count of scans yielded with it, its identity)
        self.recent_scans: deque[tuple[int, dict[str, Any]]] = deque(maxlen=2)
        #: the next-scan predictive score of the current (or last) run
        self.score = PredictiveScore(predictive_warm_up_scans)
        #: where an odometry gave the first scan other poses than its source: the odometry's map
        #: frame in the source's, ``[x_m, y_m, yaw_rad]`` (a source's ground truth is in its frame)
        self.frame_in_source: np.ndarray | None = None
        #: called with each scan before any stage sees it (a run keeps the states to go back to)
        self.scan_starting: Callable[[Scan], None] | None = None
        self._info: RunInfo | None = None
        self._origins: dict[int, Any] = {}

    @property
    def grid(self) -> GridSpec:
        """The map grid as configured (the map's own extent: ``store.map_spec()``)."""
        return self.store.spec

    def components(self) -> dict[str, Any]:
        """The pipeline's components by config key, in pipeline order (an odometry only if it has one)."""
        return {kind.key: getattr(self, kind.key) for kind in SINGLE if getattr(self, kind.key) is not None}

    @property
    def run_info(self) -> RunInfo:
        """The :class:`RunInfo` the observers of the current (or last) run were given."""
        if self._info is None:
            self._info = self.info()
        return self._info

    def info(self, scans_before: int = 0) -> RunInfo:
        """What the observers are told when a run starts (a new object, from the components as
        they are; ``scans_before``: a resumed run's scans passed over)."""
        source = self.source
        return RunInfo(
            config=copy.deepcopy(self.config),
            grid=self.store.spec,
            components={key: getattr(c, "name", type(c).__name__) for key, c in self.components().items()},
            source=source.describe() if isinstance(source, Describes) else getattr(source, "name", type(source).__name__),
            expected_scans=source.expected_scans if isinstance(source, CountsScans) else None,
            output_dir=self.output_dir,
            scans_before=scans_before,
        )

    @property
    def threads_used(self) -> int:
        """The compiled kernels' threads in a run: ``threads``, at most as many as numba has
        (every core numba may use where ``threads`` is None)."""
        return min(self.threads or numba.config.NUMBA_NUM_THREADS, numba.config.NUMBA_NUM_THREADS)

    def steps(self, *, skip_scans: int = 0, latencies: Latencies | None = None,
              last_skipped: Mapping[str, Any] | None = None) -> Iterator[StepResult]:
        """Process the source's scans one by one, yielding each scan's :class:`StepResult`.

        ``skip_scans`` scans are read and passed over first (a resumed run's fast-forward); the
        last of them must be ``last_skipped`` (:func:`scan_identity`) where it is given. A
        scan from a live source, which says when it arrived, has its latency measured after its
        filter update (:attr:`StepResult.latency_s`, summed up in :attr:`latencies`: a new
        :class:`Latencies`, or ``latencies``, a resumed run's so far).
        """
        # numba's thread count is the calling thread's own setting, and the caller's again after
        previous = numba.get_num_threads()
        numba.set_num_threads(self.threads_used)
        try:
            yield from self._steps(skip_scans, latencies, last_skipped)
        finally:
            numba.set_num_threads(previous)

    def _steps(self, skip_scans: int, latencies: Latencies | None,
               last_skipped: Mapping[str, Any] | None) -> Iterator[StepResult]:
        self.latencies = Latencies() if latencies is None else latencies
        self.recent_scans.clear()
        scans = iter(self.source)
        for done in range(skip_scans):
            # read again, not timed again: the run they were timed in counted them
            scan = self._stage("source", {}, None, next, scans, None, record=False)
            if scan is None:
                raise DataError(f"source {getattr(self.source, 'name', '')!r} yielded {done} scans, but the "
                                f"checkpoint was taken after {skip_scans}; is it the same log?")
            self._read(scan)
        if skip_scans and last_skipped is not None and self.recent_scans[-1][1] != dict(last_skipped):
            # a scan skipped as bad then, readable now (or the other way round): the count lands
            # elsewhere in the log, and a scan would be mapped twice or never
            raise DataError(f"source {getattr(self.source, 'name', '')!r}: its scan {skip_scans} is "
                            f"{_named(self.recent_scans[-1][1])}, but the checkpoint was taken after "
                            f"{_named(last_skipped)}; the log changed since (a bad scan mended, a file added or "
                            "removed): run it again from the start")
        feedback = self.likelihood.feedback if isinstance(self.likelihood, LearnsFromMap) else None
        while True:
            timings: dict[str, float] = {}
            scan = self._stage("source", timings, None, next, scans, None)
            if scan is None:
                break
            self._read(scan)
            if self.scan_starting is not None:
                self.scan_starting(scan)
            # poses: from the radar itself, or the source's passed through
            if self.odometry is not None:
                given = scan
                scan = self._stage("odometry", timings, scan, self.odometry.estimate, scan)
                if len(self.trajectory) == 0 and scan is not given:
                    self.frame_in_source = compose(_reference(given), inverse(_reference(scan)))
            # whiten: measured power to unit-scale exponential power
            power = self._stage("noise_model", timings, scan, self.noise_model.whiten, scan.power, scan.ranges_m)
            _check_finite(power, scan, self.noise_model)
            # detect: the decision per bin, with its threshold and noise estimate
            detections = self._stage("detector", timings, scan, self.detector.detect, power)
            # estimate the measurement likelihoods theta_d and theta_fa of every bin
            likelihoods = self._stage("likelihood", timings, scan, self.likelihood.estimate,
                                      power, detections, self.detector)
            # project: at most one measurement per grid cell
            measurements = self._stage("projection", timings, scan, project_with_bins,
                                       scan, detections, likelihoods, self.store)
            # the map's belief before this scan: what an estimator that learns from the map sees,
            # and what the predictive score tests against this scan's decisions
            prior_mean = self._stage("score", timings, scan, self.filter.mean_at, measurements.cells)
            if feedback is not None:
                self._stage("likelihood", timings, scan, feedback, measurements, prior_mean)
            # update the occupancy filter
            self._stage("filter", timings, scan, self.filter.update, measurements)
            # scored once the scan is in the map (a scan stopped by the memory limit is done again)
            self._stage("score", timings, scan, self.score.add, scan.index, measurements.of_bin,
                        prior_mean, detections.mask, likelihoods.theta_d, likelihoods.theta_fa)
            # latency: from the arrival of the scan's last azimuth to the end of its update
            latency_s = self._latency(scan)
            self.trajectory.add(*reference_pose(scan.azimuth_timestamps_us, scan.poses_per_azimuth(), scan.timestamp_us))

            self._count(detections.mask, measurements)
            # what the observers and the caller see: the scan's arrays as read-only views (an
            # observer writing into them changed later scans, whose source reuses an array)
            step = StepResult(*map(_read_only, (scan, detections, likelihoods, measurements)), timings, latency_s)
            self.notify("scan_done", step)
            yield step

    def _read(self, scan: Scan) -> None:
        self.recent_scans.append((int(self.source.n_scans_yielded), scan_identity(scan)))

    def identity_after(self, scans_yielded: int) -> dict[str, Any] | None:
        """:func:`scan_identity` of the scan the source yielded as its ``scans_yielded``-th, if
        it was one of the last two read."""
        return next((identity for count, identity in self.recent_scans if count == scans_yielded), None)

    def run(self, *, resume: RunSummary | None = None, skip_scans: int = 0,
            after_step: Callable[[StepResult], None] | None = None,
            last_skipped: Mapping[str, Any] | None = None) -> RunSummary:
        """Process every scan; return the summary. Observers see the start and the end.

        Parameters
        ----------
        resume : RunSummary or None
            The counters of the run this one continues (a checkpoint's); None starts afresh.
        skip_scans : int
            Source scans to pass over first (see :meth:`steps`).
        last_skipped : mapping or None
            The identity the last of them must have (see :meth:`steps`).
        after_step : callable or None
            Called with each step once the filter has taken it (checkpointing).
        """
        self.summary = resume if resume is not None else RunSummary()
        if resume is None:
            self.trajectory = TrajectoryRecorder()
            self.frame_in_source = None
            self.score = PredictiveScore(self.score.warm_up_scans)
        earlier_s = self.summary.wall_time_s
        self._info, self._started, self._started_hooks = None, [], set()
        try:
            self._info = self.info(skip_scans)            # a live source connects to describe itself
            self.notify("run_started")
        except BaseException as exc:
            # the observers told of the start (hooks and components) are told of the end (a live
            # view's process stops), and the source is closed (a radar's connection)
            self.summary.error = str(exc) or type(exc).__name__
            if self._info is not None:
                self._ended_early = True
                try:
                    with contextlib.suppress(Exception):
                        self.notify("run_finished", self.summary)
                finally:
                    self._ended_early = False
            if isinstance(self.source, Closes):
                with contextlib.suppress(Exception):
                    self.source.close()
            raise
        start = time.perf_counter()
        failure = None
        try:
            for step in self.steps(skip_scans=skip_scans, latencies=None if resume is None else self.latencies,
                                   last_skipped=last_skipped):
                if after_step is not None:
                    # the wall time so far, for a checkpoint taken now
                    self.summary.wall_time_s = earlier_s + time.perf_counter() - start
                    after_step(step)
        except BaseException as exc:
            self.summary.error = str(exc) or type(exc).__name__
            failure = exc
            raise
        finally:
            self.summary.wall_time_s = earlier_s + time.perf_counter() - start
            self.summary.scans_yielded = int(self.source.n_scans_yielded)
            if isinstance(self.source, Closes):
                self.source.close()
            try:
                self.notify("run_finished", self.summary)
            except PluginError as exc:
                if failure is None:
                    raise
                # the run's own error is the one to report; an observer's failing after it, a note
                failure.add_note(f"then {exc}")
        return self.summary

    def _stage(self, stage: str, timings: dict[str, float], scan: Scan | None,
               function: Callable[..., Any], *args: Any, record: bool = True) -> Any:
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
        if record:
            self.summary.timings_s[stage] = self.summary.timings_s.get(stage, 0.0) + elapsed
        return result

    def _latency(self, scan: Scan) -> float | None:
        """Seconds since ``scan`` was complete at its source (the same monotonic clock), recorded."""
        if scan.received_monotonic_s is None:
            return None
        latency_s = time.monotonic() - scan.received_monotonic_s
        self.latencies.add(latency_s)
        return latency_s

    def _count(self, mask: np.ndarray, measurements: Any) -> None:
        self.summary.scans_processed += 1
        self.summary.detections += int(np.count_nonzero(mask))
        self.summary.cell_updates += len(measurements)
        self.summary.bins_inside_grid += measurements.n_bins_inside
        self.summary.bins_outside_grid += measurements.n_bins_outside

    def notify(self, event: str, value: Any = None) -> None:
        """Tell the observers of ``event``: the plugins' hooks, then the observer components.

        Parameters
        ----------
        event : str
            ``run_started``, ``scan_done`` (``value`` is the :class:`StepResult`) or
            ``run_finished`` (``value`` is the :class:`RunSummary`).
        value : StepResult, RunSummary or None

        An observer that raises stops the run with its plugin (or its name) in the message; of
        ``run_finished`` every observer is told first (a recording is closed), and the first
        error raised after, the others as its notes.
        """
        if self._info is None:
            self._info = self.info()
        info = self._info
        errors: list[PluginError] = []

        def failed(error: PluginError, cause: Exception) -> None:
            error.__cause__ = cause
            if event != "run_finished":
                raise error
            errors.append(error)

        if event == "run_started":
            self._started, self._started_hooks = [], set()
        if self.host is not None:
            arguments = {OBSERVER_ARGUMENTS[event]: value, "info": info}
            hook = f"radarmap_{event}"
            for impl in reversed(getattr(self.host.pm.hook, hook).get_hookimpls()):
                if event == "run_finished" and self._ended_early and impl.plugin_name not in self._started_hooks:
                    continue               # a start that failed: only the plugins told of it
                try:
                    impl.function(**{name: arguments[name] for name in impl.argnames})
                    if event == "run_started":
                        self._started_hooks.add(impl.plugin_name)
                except Exception as exc:
                    failed(PluginError(f"{self.host.plugin_of(impl.plugin_name)}: observer {hook} raised "
                                       f"{type(exc).__name__}: {exc}"), exc)
        for observer in self.observers:
            if event == "run_finished" and self._ended_early and observer not in self._started:
                continue
            try:
                getattr(observer, event)(info if value is None else value)
                if event == "run_started":
                    self._started.append(observer)
            except Exception as exc:
                name = getattr(observer, "name", type(observer).__name__)
                origin = f"{self._origins[id(observer)]}: " if id(observer) in self._origins else ""
                failed(PluginError(f"{origin}observer {name!r}: {event} raised {type(exc).__name__}: {exc}"), exc)
        if errors:
            for other in errors[1:]:
                errors[0].add_note(str(other))
            raise errors[0]


def _read_only(value: Any) -> Any:
    """A copy of a dataclass object whose arrays are read-only views of its arrays (no data copied)."""
    out = copy.copy(value)
    for item in fields(value):
        array = getattr(value, item.name)
        if isinstance(array, np.ndarray) and array.flags.writeable:
            view = array.view()
            view.flags.writeable = False
            object.__setattr__(out, item.name, view)
    return out


def scan_identity(scan: Scan) -> dict[str, Any]:
    """What tells a scan from the others of its log: its time and its label (a file's name)."""
    return {"timestamp_us": int(scan.timestamp_us), "label": scan.label}


def _named(identity: Mapping[str, Any]) -> str:
    return identity.get("label") or f"the scan of {identity.get('timestamp_us')} us"


def project_with_bins(scan: Scan, detections: Any, likelihoods: Any, store: BlockStore) -> Any:
    """:func:`radarmap.projection.project_to_grid`, each bin told its measurement (the score's)."""
    return project_to_grid(scan, detections, likelihoods, store, index_bins=True)


def _check_finite(power: np.ndarray, scan: Scan, noise_model: Any) -> None:
    """A whitening that overflowed (a Rayleigh envelope's square, a Weibull power of a finite
    scan) would spread NaN through the detectors' running sums: a clear error instead."""
    if math.isfinite(float(np.sum(power))) or np.isfinite(power).all():     # one pass, and a sum can overflow
        return
    bad = np.argwhere(~np.isfinite(power))
    raise DataError(f"{scan.label or f'scan {scan.index}'}: noise model {getattr(noise_model, 'name', '')!r} made "
                    f"{len(bad)} bins non-finite (the first at azimuth {bad[0][0]}, bin {bad[0][1]}); expected "
                    "finite whitened power")


def _reference(scan: Scan) -> np.ndarray:
    return reference_pose(scan.azimuth_timestamps_us, scan.poses_per_azimuth(), scan.timestamp_us)[1]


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
        The registry entry of each slot's component (``exporter:NAME`` for a list's members).
    host : PluginHost
    """

    pipeline: Pipeline
    exporters: list[Any]
    output_dir: Path
    effective_config: dict[str, Any]
    components: dict[str, ComponentEntry]
    host: PluginHost


def build_pipeline(config: RawConfig, *, host: PluginHost | None = None,
                   output_dir: str | Path | None = None, observers: Iterable[Any] = ()) -> Assembly:
    """Validate ``config`` completely and construct every component. Reads no scan data.

    Parameters
    ----------
    config : RawConfig
        As returned by :func:`radarmap.read_config`.
    host : PluginHost or None
        The plugins to use; None loads them (entry points as the environment says).
    output_dir : str or Path or None
        Overrides ``output.dir``.
    observers : iterable
        Further observer objects for the run, after the config's.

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
    threads = None if data.get("threads") is None else convert(data["threads"], int, "threads", None)
    if threads is not None and threads < 1:
        raise ConfigError(f"threads: must be a positive integer (or null for every core), got {threads}")
    grid = params_from_mapping(GridSpec, _section(data, "grid"), "grid")
    output = params_from_mapping(OutputParams, _section(data, "output"), "output")
    registries = {kind.name: Registry(kind.name, host) for kind in SINGLE + LISTS}
    try:
        store = BlockStore(grid)
    except ParameterError as exc:
        raise ConfigError(f"grid.{exc}") from None

    def context_for(key: str) -> BuildContext:
        # each component's random stream comes from the seed and its config key, not its position
        def create(kind_name: str, mapping: Any) -> Any:
            return registries[kind_name].create(mapping, f"{key} ({kind_name})", context)
        context = BuildContext(grid=grid, rng=component_rng(seed, key), create=create, store=store)
        return context

    parts: dict[str, Any] = {}
    entries: dict[str, ComponentEntry] = {}
    effective: dict[str, Any] = {"seed": seed}
    for kind in SINGLE:
        section = data[kind.key] if kind.key in data or kind.default is None else kind.default
        entry, params = registries[kind.name].params(section, kind.key, base_dir=config.base_dir)
        try:
            parts[kind.key] = construct(entry, params, kind.key, context_for(kind.key))
        except MemoryLimitError as exc:
            # a bounded grid's layers, made whole with the filter: no scan read, nothing to resume
            raise ConfigError(f"{exc}: the grid does not fit before any scan (a larger grid.max_memory_gb, a "
                              "coarser grid.resolution_m, or a growing grid with grid.size_m: null)") from None
        entries[kind.key] = entry
        effective[kind.key] = {"type": entry.name, **to_plain(params)}

    built: dict[str, list[Any]] = {}
    origins: dict[int, Any] = {}
    plain: dict[str, list[dict[str, Any]]] = {}
    for kind in LISTS:
        built[kind.name], plain[kind.name] = [], []
        for i, section in enumerate(_members(kind, data, output)):
            where = f"{kind.key}[{i}]"
            entry, params = registries[kind.name].params(section, where, base_dir=config.base_dir)
            if f"{kind.name}:{entry.name}" in entries:
                raise ConfigError(f"{where}: {kind.name} {entry.name!r} is listed twice")
            component = construct(entry, params, where, context_for(f"{kind.key}.{entry.name}"))
            built[kind.name].append(component)
            origins[id(component)] = entry.plugin
            entries[f"{kind.name}:{entry.name}"] = entry
            plain[kind.name].append({"type": entry.name, **to_plain(params)})

    out = Path(output_dir if output_dir is not None else output.dir).expanduser()
    effective["grid"] = to_plain(grid)
    effective["output"] = {"dir": str(out), "predictive_warm_up_scans": output.predictive_warm_up_scans}
    if threads is not None:
        effective["threads"] = threads
    for kind in LISTS:
        section, _, field = kind.key.rpartition(".")
        if section:
            effective[section][field] = plain[kind.name]
        elif plain[kind.name]:
            effective[kind.key] = plain[kind.name]
    observers = list(observers)
    if len({id(o) for o in observers}) < len(observers):
        raise ConfigError("observers: one observer object is given twice (it would be told of every event twice)")
    pipeline = Pipeline(store=store, host=host, config=effective, observers=[*built["observer"], *observers],
                        output_dir=out, threads=threads, predictive_warm_up_scans=output.predictive_warm_up_scans,
                        **parts)
    pipeline._origins = origins
    # components that depend on one another check the pairing now, before any data is read
    for component in [*parts.values(), *(c for kind in LISTS for c in built[kind.name])]:
        if isinstance(component, Validates):
            component.validate(pipeline)
    return Assembly(pipeline, built["exporter"], out, effective, entries, host)


def _section(data: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    section = data.get(key) or {}
    if not isinstance(section, Mapping):
        raise ConfigError(f"{key}: expected a mapping, got {section!r}")
    return section


def _members(kind: Kind, data: Mapping[str, Any], output: OutputParams) -> list[Any]:
    """The configured members of a list kind: a top-level list, or a field of ``output``."""
    section, _, field = kind.key.rpartition(".")
    value = getattr(output, field) if section else data.get(kind.key) or []
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{kind.key}: expected a list of {kind.name} names or of mappings with a "
                          f"'type', got {value!r}")
    return list(value)
