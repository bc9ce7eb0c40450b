"""Hook specifications: every way a plugin can extend radarmap.

Registration hooks, one per component kind, are called once when the component registries
are built, after every plugin is loaded. They return component **classes**, never instances.
Each class has a lowercase ``name`` (its config ``type``, unique across plugins), a frozen
dataclass ``Params`` and ``__init__(self, params, *, context)``. A component that depends on
another may define ``validate(pipeline)``, called once the pipeline is assembled and before any
data is read, raising ``ConfigError`` for a pairing that cannot work.

Observer hooks are called by the pipeline while it runs. They take no part in the
computation: progress displays, loggers and live viewers are observers. An exception raised by
an observer stops the run with an error naming its plugin.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

from .markers import hookspec

if TYPE_CHECKING:
    from .pipeline import Pipeline, RunSummary
    from .types import StepResult


# -- registration hooks: one per component kind ----------------------------------------------


@hookspec
def radarmap_sources() -> Iterable[type]:
    """Return scan source classes (simulators, log readers, hardware clients), selectable as ``source.type``.

    A source's ``Params`` inherits from :class:`radarmap.SourceParams`, so it takes
    ``max_scans``; the class implements ``__iter__() -> Iterator[Scan]`` yielding complete scans
    in time order, and sets ``n_scans_yielded``. Subclassing :class:`radarmap.ScanSource` does both.
    It may provide ``expected_scans`` (int or None), ``ground_truth(grid) -> GroundTruth | None``,
    ``describe() -> str`` and ``close()``. The constructor validates its parameters and may check
    that files exist, but reads no scan data.

    :returns: the source classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_noise_models() -> Iterable[type]:
    """Return noise model classes, selectable as ``noise_model.type``.

    A noise model implements ``whiten(power, ranges_m) -> ndarray``: the transform of the
    scan's values (power, or the envelope, as the model says) of shape ``(n_azimuths, n_bins)``
    to the exponential power domain in which every detector's false-alarm formulas hold;
    ``ranges_m`` (shape ``(n_bins,)``) are the bin centres, for models fitted on a range window.
    It may provide ``report() -> dict`` (e.g. fitted parameters), which goes into ``run.json``.

    :returns: the noise model classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_detectors() -> Iterable[type]:
    """Return detector classes, selectable as ``detector.type``.

    A detector implements ``detect(power) -> Detections`` on whitened power of shape
    ``(n_azimuths, n_bins)``, has the attribute ``pfa`` (its design false-alarm probability), and
    ``pd(snr, detections=None)``: its probability of detection of a Swerling I target of mean
    linear SNR ``snr`` at every bin of the scan ``detections`` came from (edge bins have their
    own windows), or for a full window when ``detections`` is None. Detectors that estimate the
    noise also give ``noise_relative_variance(detections=None)``, ``Var(mu_hat) / mu^2``.

    :returns: the detector classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_likelihoods() -> Iterable[type]:
    """Return measurement likelihood estimator classes, selectable as ``likelihood.type``.

    An estimator implements ``estimate(power, detections, detector) -> Likelihoods``: per bin
    the probability of detection given an occupied cell and of false alarm given an empty one,
    with their uncertainty. One that learns from the map defines ``feedback(measurements,
    prior_mean)``, called before each filter update with the map's occupancy of the measured
    cells.

    :returns: the likelihood estimator classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_filters() -> Iterable[type]:
    """Return occupancy filter classes, selectable as ``filter.type``.

    A filter is built for the run's grid (``context.grid``), implements
    ``update(measurements: CellMeasurements) -> None``, ``mean_at(cells) -> ndarray`` (the
    current occupancy probability of flat cell indices) and ``map() -> OccupancyMap``, the
    latter giving per cell a mean occupancy and a variance whose meaning it states.

    :returns: the filter classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_exporters() -> Iterable[type]:
    """Return map exporter classes, selectable by name in ``output.exporters``.

    An exporter implements ``export(occupancy_map, directory) -> list[Path]``, writing its files
    into ``directory`` (a staging folder the run moves into place when every exporter has
    succeeded) and returning their paths.

    :returns: the exporter classes this plugin provides; ``[]`` for none.
    """


# -- observer hooks: progress, logging, live viewers -------------------------------------------


@hookspec
def radarmap_run_started(pipeline: Pipeline, config: Mapping[str, Any]) -> None:
    """Called once before the first scan is read.

    :param pipeline: the assembled pipeline; ``pipeline.source.expected_scans`` may give the
        number of scans to come (or None).
    :param config: the effective configuration, every default filled in (empty when the
        pipeline was built from objects rather than a config).
    """


@hookspec
def radarmap_scan_done(pipeline: Pipeline, step: StepResult) -> None:
    """Called after each scan has updated the map.

    :param pipeline: the running pipeline.
    :param step: the scan and every stage's output for it; treat it as read-only.
    """


@hookspec
def radarmap_run_finished(pipeline: Pipeline, summary: RunSummary) -> None:
    """Called once after the last scan, before the outputs are written (also after an error).

    :param pipeline: the pipeline.
    :param summary: scan counts and per-stage timings; ``summary.error`` is the message of the
        error that stopped the run, or None.
    """
