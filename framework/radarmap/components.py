"""The contracts of components: one Protocol per kind, and small Protocols for what is optional.

A kind's Protocol (:class:`Source`, :class:`Odometry`, :class:`NoiseModel`, :class:`Detector`,
:class:`Likelihood`, :class:`Filter`, :class:`Exporter`, :class:`Observer`) lists what every component of that kind
has; the registry checks each registered class against it and names what is missing. The
capability Protocols (:class:`Validates`, :class:`Reports`, :class:`LearnsFromMap`, ...) are
what a component *may* have; the framework asks ``isinstance(component, Reports)`` rather
than looking for attributes by name. They are ``runtime_checkable``: ``isinstance`` checks
that the members exist, not their signatures, which the docstrings state.

Every component class also has a lowercase ``name`` (its config ``type``, unique within its
kind), a frozen dataclass ``Params`` (typed fields with defaults, range checks in
``__post_init__``; a config section's keys other than ``type`` are its fields) and
``__init__(self, params, *, context)``; the registry checks these too.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .types import (
    CellMeasurements,
    Detections,
    GridSpec,
    GroundTruth,
    Likelihoods,
    OccupancyMap,
    RunInfo,
    RunSummary,
    Scan,
    StepResult,
)

# -- one Protocol per kind -----------------------------------------------------------------


@runtime_checkable
class Source(Protocol):
    """Yields complete scans in time order.

    A source's ``Params`` inherits from :class:`radarmap.SourceParams` (``max_scans``,
    ``on_bad_scan``). Subclassing :class:`radarmap.ScanSource` gives all of this. The
    constructor checks its parameters (and that files exist) but reads no scan data.

    Attributes
    ----------
    n_scans_yielded : int
        Scans yielded so far by the current iteration.
    """

    n_scans_yielded: int

    def __iter__(self) -> Iterator[Scan]: ...


@runtime_checkable
class Odometry(Protocol):
    """Gives every scan its poses, from the scans themselves (radar odometry) or the source's.

    It sees each scan before any other stage, in time order, and returns it with
    ``azimuth_poses`` (and ``pose``) in the map frame: that of the first scan, for an odometry
    that estimates the poses. It may keep state from scan to scan; it never changes the power.
    """

    def estimate(self, scan: Scan) -> Scan:
        """Return ``scan`` with its poses (a new :class:`radarmap.Scan`, or ``scan`` itself)."""
        ...


@runtime_checkable
class NoiseModel(Protocol):
    """Whitens a scan to unit-scale exponential power, where the detectors' formulas hold."""

    def whiten(self, power: np.ndarray, ranges_m: np.ndarray) -> np.ndarray:
        """Whiten one scan.

        Parameters
        ----------
        power : ndarray, shape (n_azimuths, n_bins)
            The scan's values (power, or the envelope, as the model says).
        ranges_m : ndarray, shape (n_bins,)
            Bin centres in metres, for models fitted on a range window.

        Returns
        -------
        ndarray, shape (n_azimuths, n_bins)
            Exponential power.
        """
        ...


@runtime_checkable
class Detector(Protocol):
    """Decides per bin whether a target is present, and knows its own detection curve.

    Attributes
    ----------
    pfa : float
        The design probability of false alarm.
    """

    pfa: float

    def detect(self, power: np.ndarray) -> Detections:
        """Detect on whitened power of shape ``(n_azimuths, n_bins)``."""
        ...

    def pd(self, snr: np.ndarray, detections: Detections | None = None) -> np.ndarray:
        """Probability of detection of a Swerling I target of mean linear SNR ``snr``.

        Parameters
        ----------
        snr : ndarray
            Mean linear signal-to-noise ratio, broadcastable to the scan's shape.
        detections : Detections or None
            The scan the bins came from (edge bins have windows of their own); None for a
            full window.

        Returns
        -------
        ndarray
            Pd per bin, in [0, 1].
        """
        ...


@runtime_checkable
class Likelihood(Protocol):
    """Estimates per bin the measurement likelihoods theta_d and theta_fa, with their uncertainty."""

    def estimate(self, power: np.ndarray, detections: Detections, detector: Detector) -> Likelihoods:
        """Estimate the likelihoods of every bin of a scan of shape ``(n_azimuths, n_bins)``."""
        ...


@runtime_checkable
class Filter(Protocol):
    """The occupancy filter: per cell a mean occupancy and a variance whose meaning it states.

    It keeps its state over the map's cells (``context.store``, a :class:`radarmap.BlockStore`:
    ``store.layers(...)`` grow with the map) and addresses them by flat pool index.
    """

    def update(self, measurements: CellMeasurements) -> None:
        """Take one scan's cell measurements."""
        ...

    def mean_at(self, cells: np.ndarray) -> np.ndarray:
        """Current occupancy probability of the flat cell indices ``cells``, shape (n,)."""
        ...

    def map(self) -> OccupancyMap:
        """The map as it stands."""
        ...


@runtime_checkable
class Exporter(Protocol):
    """Writes the finished map to files."""

    def export(self, occupancy_map: OccupancyMap, directory: Path) -> list[Path]:
        """Write into ``directory`` (a staging folder, moved into place when every exporter has
        succeeded) and return the paths written."""
        ...


@runtime_checkable
class Observer(Protocol):
    """Sees a run as it goes (live views, loggers); nothing it does changes the map."""

    def run_started(self, info: RunInfo) -> None:
        """Called once before the first scan is read."""
        ...

    def scan_done(self, step: StepResult) -> None:
        """Called after each scan has updated the map; ``step`` is read-only."""
        ...

    def run_finished(self, summary: RunSummary) -> None:
        """Called once after the last scan (also after an error), before the outputs are written."""
        ...


# -- capabilities: what a component may have ------------------------------------------------


@runtime_checkable
class Validates(Protocol):
    """Checks its pairing with the other components once the pipeline is assembled."""

    def validate(self, pipeline: Any) -> None:
        """Raise :class:`radarmap.ConfigError` for a pairing that cannot work.

        ``pipeline`` is the assembled :class:`radarmap.pipeline.Pipeline`; its attributes
        ``source``, ``noise_model``, ``detector``, ``likelihood`` and ``filter`` are the
        components. Called before any data is read.
        """
        ...


@runtime_checkable
class Reports(Protocol):
    """Has something to say in ``run.json`` (fitted parameters, counters)."""

    def report(self) -> Mapping[str, Any]:
        """A JSON-able mapping, stored under ``reports.<config key>``."""
        ...


@runtime_checkable
class Describes(Protocol):
    """Says in one line what it reads (printed when a run starts, stored in ``run.json``)."""

    def describe(self) -> str: ...


@runtime_checkable
class Closes(Protocol):
    """Holds files or connections, released at the end of every run."""

    def close(self) -> None: ...


@runtime_checkable
class CountsScans(Protocol):
    """A source that knows, before reading, how many scans it will yield (None if unknown)."""

    expected_scans: int | None


@runtime_checkable
class SkipsBadScans(Protocol):
    """A source that can skip unreadable scans (``on_bad_scan: skip``) and lists their errors."""

    skipped_scans: list[str]


@runtime_checkable
class LiveSource(Protocol):
    """A source whose scans cannot be read again (a radar on the network).

    A resumed run is not fast-forwarded over it. ``live`` is True.
    """

    live: bool


@runtime_checkable
class HasGroundTruth(Protocol):
    """A source that knows the true occupancy (a simulator, a log with a truth file)."""

    def ground_truth(self, grid: GridSpec) -> GroundTruth | None:
        """The ground truth on ``grid`` in the map frame, or None where this source has none."""
        ...


@runtime_checkable
class LearnsFromMap(Protocol):
    """A likelihood estimator that learns from the map's belief before each filter update."""

    def feedback(self, measurements: CellMeasurements, prior_mean: np.ndarray) -> None:
        """``prior_mean`` (shape (n,)) is the occupancy of ``measurements.cells`` before this scan."""
        ...


@runtime_checkable
class EstimatesNoise(Protocol):
    """A detector that estimates the noise power and knows that estimate's spread."""

    def noise_relative_variance(self, detections: Detections | None = None) -> Any:
        """``Var(mu_hat) / mu**2`` per bin of the scan of ``detections`` (a full window for None)."""
        ...


@runtime_checkable
class KnowsPdSlope(Protocol):
    """A detector that gives its detection curve and its slope in one pass."""

    def pd_slope(self, snr: np.ndarray, detections: Detections | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(pd, d pd / d snr)`` per bin, as :meth:`Detector.pd` takes its arguments."""
        ...


@runtime_checkable
class TabulatesPd(Protocol):
    """A detector whose Swerling I curves are tabulated per window (method.md 9), for an
    estimator that evaluates them at every bin in one pass."""

    def pd_table(self, detections: Detections | None = None) -> Any:
        """The tables for the bins of the scan of ``detections``: an object with
        ``window_of_bin`` (n_bins,), ``pd``, ``pd_du``, ``pd_du2`` (n_windows, n_knots) on knots
        ``u_step`` apart in ``u = log(1 + snr)`` (``radarmap_plugins.detectors.curves.PdTable``).
        Returning the same object again promises that ``pd`` and ``pd_slope`` are unchanged for
        such a scan too (the swerling1 estimator keeps values of them on that promise)."""
        ...


@runtime_checkable
class Checkpointable(Protocol):
    """A component whose state is not in plain attributes saves and restores it itself.

    Without these, a checkpoint saves every attribute that is an array, a number, a string,
    a list of those or a ``numpy.random.Generator``.
    """

    def checkpoint_state(self) -> Mapping[str, Any]:
        """The state, as arrays, numbers, strings and lists of those."""
        ...

    def restore_state(self, state: Mapping[str, Any]) -> None:
        """Put back a state from :meth:`checkpoint_state` into a freshly built component."""
        ...


@runtime_checkable
class CannotResume(Protocol):
    """A component whose state a checkpoint cannot hold (a library's internals): a run with it
    is refused ``checkpoint_every`` before any scan, and stops at its memory limit without one."""

    def resume_refusal(self) -> str:
        """Why a run with it cannot be resumed, a sentence for the error."""
        ...


@runtime_checkable
class Commits(Protocol):
    """An observer that writes a file into the output folder under a temporary name: told to hold
    it when the run starts, it names it once the run's outputs are in place, so that a run failing
    after its scans (in its exports) leaves an earlier run's file as it was."""

    def hold(self) -> None:
        """Keep the file under its temporary name at the run's end, until :meth:`commit`."""
        ...

    def commit(self, ok: bool) -> None:
        """The run's outputs are in place (``ok``), or the run failed after its end: name the file."""
        ...


@runtime_checkable
class NamesOutputs(Protocol):
    """An exporter (or an observer that records to a file) that knows from its parameters alone
    what it will write into the output folder, so that two writing the same file are refused
    before any scan is read, not after the mapping."""

    def output_names(self) -> list[str]:
        """The names of the files and folders it writes into the output folder (the first part
        of each path it will return from ``export``)."""
        ...


CAPABILITIES = (Validates, Reports, Describes, Closes, CountsScans, SkipsBadScans, LiveSource, HasGroundTruth,
                LearnsFromMap, EstimatesNoise, KnowsPdSlope, TabulatesPd, Checkpointable, CannotResume,
                NamesOutputs, Commits)
