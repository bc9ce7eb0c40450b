"""The data passed between pipeline stages.

All are frozen dataclasses validated on construction. Arrays are treated as read-only: every
stage returns new arrays. Polar arrays are shaped ``(n_azimuths, n_bins)``; per-bin quantities
that do not depend on the azimuth may be given with shape ``(n_bins,)`` or as scalars, and are
broadcast. Grids are indexed ``[iy, ix]`` with row 0 at the lowest y.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import se2
from .errors import DataError
from .grid import BlockStore, GridSpec


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A rigid transform in SE(2): the pose of a frame in a parent frame.

    Attributes
    ----------
    x_m, y_m : float
        Translation in metres.
    yaw_rad : float
        Rotation in radians, counter-clockwise (z up).
    """

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0

    def as_array(self) -> np.ndarray:
        """Return ``[x_m, y_m, yaw_rad]``, shape (3,)."""
        return np.array([self.x_m, self.y_m, self.yaw_rad])

    def as_matrix(self) -> np.ndarray:
        """Return the homogeneous matrix, shape (3, 3)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([[c, -s, self.x_m], [s, c, self.y_m], [0.0, 0.0, 1.0]])

    @classmethod
    def from_matrix(cls, matrix: np.ndarray) -> Pose2D:
        """Build a pose from a homogeneous matrix, shape (3, 3)."""
        return cls(float(matrix[0, 2]), float(matrix[1, 2]), math.atan2(matrix[1, 0], matrix[0, 0]))

    def compose(self, other: Pose2D) -> Pose2D:
        """Return ``self * other``: ``other`` expressed in this pose's parent frame."""
        return Pose2D(*map(float, se2.compose(self.as_array(), other.as_array())))

    def inverse(self) -> Pose2D:
        """Return the inverse transform."""
        return Pose2D(*map(float, se2.inverse(self.as_array())))

    def transform(self, points_xy: np.ndarray) -> np.ndarray:
        """Map points from this pose's frame to its parent frame.

        Parameters
        ----------
        points_xy : ndarray, shape (..., 2)
            Points in metres.

        Returns
        -------
        ndarray, shape (..., 2)
        """
        points_xy = np.asarray(points_xy, dtype=float)
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        x, y = points_xy[..., 0], points_xy[..., 1]
        return np.stack([self.x_m + c * x - s * y, self.y_m + s * x + c * y], axis=-1)


def _fail(label: str, message: str) -> None:
    raise DataError(f"{label or 'scan'}: {message}")


@dataclass(frozen=True, slots=True)
class Scan:
    """One radar revolution (or sector) in polar form.

    Attributes
    ----------
    power : ndarray, shape (n_azimuths, n_bins)
        Linear (square-law) power, finite and non-negative; or the envelope (its square root)
        from a source configured to deliver it, for an envelope noise model.
    azimuths_rad : ndarray, shape (n_azimuths,)
        Beam angle of each row in the sensor frame, counter-clockwise from the sensor's x axis.
    resolution_m : float
        Range bin size; bin ``k`` is centred at ``(k + 0.5) * resolution_m``.
    timestamp_us : int
        UNIX time of the scan in microseconds (the first azimuth's time where known).
    pose : Pose2D
        ``T_map_sensor`` at ``timestamp_us``.
    azimuth_timestamps_us : ndarray of int64, shape (n_azimuths,), optional
        Time of each azimuth, where the sensor reports it.
    azimuth_poses : ndarray, shape (n_azimuths, 3), optional
        ``T_map_sensor`` of each azimuth as ``[x_m, y_m, yaw_rad]`` (motion compensation);
        where absent, every azimuth uses ``pose``.
    index : int
        Position of the scan in its source, counted from 0.
    label : str
        Where the scan came from (a file name), for messages.
    received_monotonic_s : float or None
        ``time.monotonic()`` when the scan was complete at the source (its last azimuth
        arrived), for a live source; the pipeline measures the scan's latency from it. None
        for a log.
    """

    power: np.ndarray
    azimuths_rad: np.ndarray
    resolution_m: float
    timestamp_us: int
    pose: Pose2D
    azimuth_timestamps_us: np.ndarray | None = None
    azimuth_poses: np.ndarray | None = None
    index: int = 0
    label: str = ""
    received_monotonic_s: float | None = None

    def __post_init__(self) -> None:
        label = self.label or f"scan {self.index}"
        power = self.power
        if not isinstance(power, np.ndarray) or power.ndim != 2:
            _fail(label, f"power must be a 2-D array (n_azimuths, n_bins), got {np.shape(power)}")
        if power.shape[0] < 1 or power.shape[1] < 1:
            _fail(label, f"power has an empty axis: shape {power.shape}")
        if not np.issubdtype(power.dtype, np.floating):
            _fail(label, f"power must be floating point linear power, got dtype {power.dtype}")
        if np.shape(self.azimuths_rad) != (power.shape[0],):
            _fail(label, f"azimuths_rad has shape {np.shape(self.azimuths_rad)}, "
                         f"expected ({power.shape[0]},) to match power {power.shape}")
        if not np.all(np.isfinite(self.azimuths_rad)):
            _fail(label, "azimuths_rad contains non-finite values")
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            _fail(label, f"resolution_m must be a positive number, got {self.resolution_m!r}")
        bad = ~np.isfinite(power)
        if bad.any():
            a, k = np.argwhere(bad)[0]
            _fail(label, f"power is {power[a, k]} at azimuth {a}, bin {k} ({int(bad.sum())} such bins); "
                         "expected finite linear power")
        if power.min() < 0:
            a, k = np.argwhere(power < 0)[0]
            _fail(label, f"power is negative ({power[a, k]:g}) at azimuth {a}, bin {k}; "
                         "expected linear power >= 0 (convert dB at the source)")
        if self.azimuth_timestamps_us is not None and np.shape(self.azimuth_timestamps_us) != (power.shape[0],):
            _fail(label, f"azimuth_timestamps_us has shape {np.shape(self.azimuth_timestamps_us)}, "
                         f"expected ({power.shape[0]},)")
        if self.azimuth_poses is not None:
            if np.shape(self.azimuth_poses) != (power.shape[0], 3):
                _fail(label, f"azimuth_poses has shape {np.shape(self.azimuth_poses)}, "
                             f"expected ({power.shape[0]}, 3)")
            if not np.all(np.isfinite(self.azimuth_poses)):
                _fail(label, "azimuth_poses contains non-finite values")
        if self.received_monotonic_s is not None and not math.isfinite(self.received_monotonic_s):
            _fail(label, f"received_monotonic_s must be a finite time, got {self.received_monotonic_s!r}")

    @property
    def n_azimuths(self) -> int:
        return self.power.shape[0]

    @property
    def n_bins(self) -> int:
        return self.power.shape[1]

    @property
    def ranges_m(self) -> np.ndarray:
        """Bin centre ranges, shape (n_bins,)."""
        return (np.arange(self.n_bins) + 0.5) * self.resolution_m

    def poses_per_azimuth(self) -> np.ndarray:
        """``T_map_sensor`` of every azimuth as ``[x_m, y_m, yaw_rad]``, shape (n_azimuths, 3)."""
        if self.azimuth_poses is not None:
            return np.asarray(self.azimuth_poses, dtype=float)
        return np.broadcast_to(self.pose.as_array(), (self.n_azimuths, 3))


@dataclass(frozen=True, slots=True)
class Detections:
    """The detector's output for one scan.

    Attributes
    ----------
    mask : ndarray of bool, shape (n_azimuths, n_bins)
        True where a target is declared (``Z = D``).
    threshold : ndarray, shape (n_azimuths, n_bins)
        The threshold applied, in the whitened (exponential power) domain.
    noise_estimate : ndarray, shape (n_azimuths, n_bins)
        The detector's estimate of the mean noise power ``mu_hat``.
    n_reference : ndarray of int, broadcastable to (n_azimuths, n_bins)
        Number of reference cells behind each noise estimate (0 for a fixed threshold).
    tested : ndarray of bool, broadcastable to (n_azimuths, n_bins)
        Bins the detector could test; the others carry no information.
    pfa : float or ndarray broadcastable to (n_azimuths, n_bins)
        Probability of false alarm of every tested bin (the design value, or per bin where
        a custom threshold factor makes it differ).
    n_floored : int
        Number of bins whose noise estimate was raised to the detector's noise floor.
    n_leading : ndarray of int or None
        Reference cells before the cell under test (the rest of ``n_reference`` lie after it),
        for detectors that treat the two halves apart.
    """

    mask: np.ndarray
    threshold: np.ndarray
    noise_estimate: np.ndarray
    n_reference: np.ndarray
    tested: np.ndarray
    pfa: float | np.ndarray
    n_floored: int = 0
    n_leading: np.ndarray | None = None

    def __post_init__(self) -> None:
        shape = np.shape(self.mask)
        if np.asarray(self.mask).dtype != bool:
            raise ValueError("Detections.mask must be a boolean array")
        for name in ("threshold", "noise_estimate"):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"Detections.{name} has shape {np.shape(getattr(self, name))}, expected {shape}")
        for name in ("n_reference", "tested"):
            try:
                np.broadcast_shapes(np.shape(getattr(self, name)), shape)
            except ValueError:
                raise ValueError(f"Detections.{name} with shape {np.shape(getattr(self, name))} "
                                 f"does not broadcast to {shape}") from None
        pfa = np.asarray(self.pfa)
        if pfa.size == 0 or not (np.all(pfa > 0.0) and np.all(pfa < 1.0)):
            raise ValueError(f"Detections.pfa must lie in (0, 1), got {self.pfa!r}")


@dataclass(frozen=True, slots=True)
class Likelihoods:
    """Measurement likelihoods of every bin: ``theta_d = p(D | occupied)``, ``theta_fa = p(D | empty)``.

    Each array broadcasts to ``(n_azimuths, n_bins)``; the standard deviations describe the
    uncertainty of the estimates (0 for deterministic likelihoods).

    Attributes
    ----------
    theta_d, theta_d_std : ndarray
        Mean and standard deviation of the probability of detection.
    theta_fa, theta_fa_std : ndarray
        Mean and standard deviation of the probability of false alarm.
    informative : ndarray of bool
        Bins whose measurement carries information; the others are not passed to the map.
    per_cell : bool
        The likelihoods describe a cell's decision as a whole (an inverse sensor model), not
        one bin's: the projection then passes the strongest bin's values on unchanged instead
        of compounding the false alarms of the cell's bins.
    """

    theta_d: np.ndarray
    theta_d_std: np.ndarray
    theta_fa: np.ndarray
    theta_fa_std: np.ndarray
    informative: np.ndarray
    per_cell: bool = False

    def __post_init__(self) -> None:
        for name in ("theta_d", "theta_fa"):
            value = np.asarray(getattr(self, name))
            # min and max carry a NaN through: a NaN fails too
            if value.size and not (np.min(value) >= 0.0 and np.max(value) <= 1.0):
                raise ValueError(f"Likelihoods.{name} must lie in [0, 1] (no NaN)")
        for name in ("theta_d_std", "theta_fa_std"):
            value = np.asarray(getattr(self, name))
            if value.size and not (np.min(value) >= 0.0 and np.max(value) < np.inf):
                raise ValueError(f"Likelihoods.{name} must be finite and >= 0 (no NaN)")
        try:
            np.broadcast_shapes(*(np.shape(getattr(self, n)) for n in
                                  ("theta_d", "theta_d_std", "theta_fa", "theta_fa_std", "informative")))
        except ValueError:
            raise ValueError("Likelihoods arrays do not broadcast to one shape") from None


@dataclass(frozen=True, slots=True)
class CellMeasurements:
    """One scan's measurements aggregated to grid cells: at most one per cell.

    Attributes
    ----------
    cells : ndarray of intp, shape (n,)
        Flat, row-major indices ``iy * n_x + ix`` of the observed cells, each once.
    detected : ndarray of bool, shape (n,)
        The cell's decision: a detection in any of its bins.
    theta_d, theta_d_std, theta_fa, theta_fa_std : ndarray, shape (n,)
        Likelihoods of the cell's decision, consistent with the aggregation.
    n_bins : ndarray of int, shape (n,)
        Number of bins aggregated into each cell.
    n_bins_inside, n_bins_outside : int
        Informative bins that fell inside and outside the grid.
    of_bin : ndarray of int32, shape (n_azimuths, n_bins), or None
        Where asked for (:func:`radarmap.projection.project_to_grid`'s ``index_bins``): for
        every bin of the scan, the index of the measurement of the cell holding its centre, -1
        for a bin left out or outside the grid.
    """

    cells: np.ndarray
    detected: np.ndarray
    theta_d: np.ndarray
    theta_d_std: np.ndarray
    theta_fa: np.ndarray
    theta_fa_std: np.ndarray
    n_bins: np.ndarray
    n_bins_inside: int = 0
    n_bins_outside: int = 0
    of_bin: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = np.shape(self.cells)
        for name in ("detected", "theta_d", "theta_d_std", "theta_fa", "theta_fa_std", "n_bins"):
            if np.shape(getattr(self, name)) != n:
                raise ValueError(f"CellMeasurements.{name} has shape {np.shape(getattr(self, name))}, expected {n}")

    def __len__(self) -> int:
        return len(self.cells)


@dataclass(frozen=True, slots=True)
class OccupancyMap:
    """A filter's estimate: per cell a mean occupancy probability and a variance.

    Attributes
    ----------
    spec : GridSpec
    mean : ndarray, shape (n_y, n_x)
        Posterior mean of P(occupied); the prior where ``observations == 0``.
    variance : ndarray, shape (n_y, n_x)
        The filter's variance of the occupancy estimate; see ``variance_meaning``.
    observations : ndarray of int, shape (n_y, n_x)
        Number of scans that measured each cell.
    variance_meaning : str
        What ``variance`` is for this filter (e.g. "Bernoulli variance p(1-p)").
    layers : mapping of str to ndarray
        Further per-cell layers a filter provides, each shape (n_y, n_x).
    """

    spec: GridSpec
    mean: np.ndarray
    variance: np.ndarray
    observations: np.ndarray
    variance_meaning: str
    layers: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("mean", "variance", "observations"):
            if np.shape(getattr(self, name)) != self.spec.shape:
                raise ValueError(f"OccupancyMap.{name} has shape {np.shape(getattr(self, name))}, "
                                 f"expected {self.spec.shape} from its GridSpec")
        for name, layer in self.layers.items():
            if np.shape(layer) != self.spec.shape:
                raise ValueError(f"OccupancyMap layer {name!r} has shape {np.shape(layer)}, expected {self.spec.shape}")


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """Ground-truth occupancy on a grid, for scoring maps.

    Attributes
    ----------
    spec : GridSpec
    occupied : ndarray of bool, shape (n_y, n_x)
    scorable : ndarray of bool, shape (n_y, n_x)
        Cells that count in metrics: False for occupied cells no beam can reach (the inside of
        a solid object).
    """

    spec: GridSpec
    occupied: np.ndarray
    scorable: np.ndarray

    def __post_init__(self) -> None:
        for name in ("occupied", "scorable"):
            if np.shape(getattr(self, name)) != self.spec.shape:
                raise ValueError(f"GroundTruth.{name} has shape {np.shape(getattr(self, name))}, "
                                 f"expected {self.spec.shape}")


@dataclass(frozen=True, slots=True)
class StepResult:
    """What one scan produced, passed to the observers after each scan.

    Attributes
    ----------
    scan, detections, likelihoods, measurements
        The stage outputs.
    timings_s : mapping of str to float
        Wall time of each stage for this scan.
    latency_s : float or None
        From the arrival of the scan's last azimuth (``scan.received_monotonic_s``) to the end
        of its filter update, monotonic clock; None where the source does not say when the
        scan arrived (a log).
    """

    scan: Scan
    detections: Detections
    likelihoods: Likelihoods
    measurements: CellMeasurements
    timings_s: Mapping[str, float]
    latency_s: float | None = None


@dataclass(frozen=True, slots=True)
class RunInfo:
    """What observers are told when a run starts.

    Attributes
    ----------
    config : mapping
        The effective configuration, every default filled in (empty for a pipeline built
        from objects rather than a config).
    grid : GridSpec
        The map grid.
    components : mapping of str to str
        Config key -> component name, e.g. ``{"detector": "os", ...}``.
    source : str
        The source's one-line description.
    expected_scans : int or None
        Scans the source says it will yield, where it knows.
    output_dir : Path or None
        Where the run's outputs go (None for a pipeline run without outputs).
    scans_before : int
        Scans of the source a resumed run passes over, mapped before it (0 for a new run).
    """

    config: Mapping[str, Any]
    grid: GridSpec
    components: Mapping[str, str]
    source: str
    expected_scans: int | None = None
    output_dir: Path | None = None
    scans_before: int = 0


@dataclass
class RunSummary:
    """What a run did; its counters go into ``run.json`` and checkpoints.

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
    timings_s: dict[str, float] = field(default_factory=dict)
    wall_time_s: float = 0.0
    detections: int = 0
    cell_updates: int = 0
    bins_inside_grid: int = 0
    bins_outside_grid: int = 0
    error: str | None = None


@dataclass(frozen=True, slots=True)
class BuildContext:
    """What a component may use from the run it belongs to.

    Attributes
    ----------
    grid : GridSpec
        The map grid, as configured.
    rng : numpy.random.Generator
        The component's own random stream, derived from the run's seed and the component's
        config key (:func:`radarmap.kinds.component_rng`).
    create : callable or None
        ``create(kind, mapping)`` builds another component from the run's own plugins (a
        simulator's clutter model, say); None outside a run, where :func:`radarmap.create`
        serves.
    store : BlockStore
        The map's cells (a filter keeps its state over them); one of its own for ``grid`` when
        not given.
    """

    grid: GridSpec
    rng: np.random.Generator
    create: Callable[[str, Any], Any] | None = None
    store: BlockStore | None = None

    def __post_init__(self) -> None:
        if self.store is None:
            object.__setattr__(self, "store", BlockStore(self.grid))
        elif self.store.spec != self.grid:
            raise ValueError("BuildContext: the store is for another grid than the context's")
