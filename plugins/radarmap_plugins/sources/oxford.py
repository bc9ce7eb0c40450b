"""The ``oxford`` source: Oxford Radar RobotCar polar PNG logs with ground-truth radar odometry."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np

from radarmap import (
    BuildContext,
    ConfigError,
    DataError,
    GridSpec,
    GroundTruth,
    Pose2D,
    Scan,
    ScanSource,
    SourceParams,
    check_range,
)
from radarmap.formats import oxford
from radarmap.geometry import compose, interpolate_poses, inverse
from radarmap.mapio import read_truth_npz, resample_truth
from radarmap_plugins.navtech.counts import EncoderCounts


#: How far the first azimuth's timestamp may lie from the file name's.
MAX_STAMP_OFFSET_US = 1_000_000
#: The longest a scan's azimuths may span: a revolution of a radar turning at 1 Hz (Navtech's
#: turn at 4 Hz); a longer span is a bad stamp, which would otherwise pass its error on to the
#: scans after it (each checked to begin after the one before ends)
MAX_SCAN_SPAN_US = 1_000_000


class OxfordSource(ScanSource):
    """Read ``radar/<timestamp>.png`` scans in time order, with poses from ``gt/radar_odometry.csv``.

    Power counts are converted to linear power at ``db_per_count``. Poses are chained from
    the odometry (each row is the newer scan's pose in the older scan's frame, at mid-scan) and,
    with ``motion_compensation``, interpolated to every azimuth's timestamp. The map frame is
    the sensor frame at the first scan's first azimuth, with z up (x forward, y left).
    """

    name: ClassVar[str] = "oxford"

    @dataclass(frozen=True, kw_only=True)
    class Params(EncoderCounts, SourceParams):
        """
        Attributes
        ----------
        path : Path
            The log folder, holding ``radar/`` and ``gt/radar_odometry.csv``.
        resolution_m : float
            Range bin size (:data:`radarmap.formats.oxford.RANGE_RESOLUTION_M`, the Oxford SDK's
            0.0432 m; the dataset paper quotes 0.0438 m).
        db_per_count : float
            Scale of the 8-bit power values.
        encoder_size : int
            Encoder counts per revolution.
        poses : "odometry" or "identity"
            Chain the odometry, or hold the sensor still at the map origin.
        motion_compensation : bool
            Interpolate a pose for every azimuth from its timestamp.
        truth : Path or None
            A ground-truth ``.npz`` (``occupied``, ``resolution_m``, ``origin_m``) in the map
            frame, e.g. the ``truth.npz`` of ``radarmap simulate``; enables metrics.
        """

        path: Path
        resolution_m: float = oxford.RANGE_RESOLUTION_M
        poses: Literal["odometry", "identity"] = "odometry"
        motion_compensation: bool = True
        truth: Path | None = None

        def __post_init__(self) -> None:
            super().__post_init__()
            check_range("resolution_m", self.resolution_m, low=0.0, low_open=True)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        super().__init__(params, context=context)
        radar = params.path / "radar"
        if not params.path.is_dir():
            raise ConfigError(f"source.path: {params.path} is not a folder; expected an Oxford log "
                              "with radar/ and gt/radar_odometry.csv (give it with --set source.path=DIR)")
        if not radar.is_dir():
            raise ConfigError(f"source.path: {params.path} has no radar/ folder of polar PNG scans")
        self._files = oxford.scan_files(radar)
        if not self._files:
            raise ConfigError(f"source.path: {radar} holds no .png scans")
        self._odometry_path = params.path / "gt" / "radar_odometry.csv"
        if params.poses == "odometry" and not self._odometry_path.is_file():
            raise ConfigError(f"source.poses: odometry, but {self._odometry_path} does not exist "
                              "(set source.poses: identity for a static sensor)")
        if params.truth is not None and not params.truth.is_file():
            raise ConfigError(f"source.truth: {params.truth} does not exist")

    def _available_scans(self) -> int:
        return len(self._files)

    def describe(self) -> str:
        return f"oxford: {self.params.path} ({self.expected_scans} of {len(self._files)} scans)"

    def ground_truth(self, grid: GridSpec) -> GroundTruth | None:
        if self.params.truth is None:
            return None
        return resample_truth(read_truth_npz(self.params.truth), grid)

    def _scans(self) -> Iterator[Callable[[], Scan]]:
        return self.scan_readers()

    def scan_readers(self) -> Iterator[Callable[[], Scan]]:
        """One function per scan file, in time order, that reads and checks that scan.

        The odometry is read and chained when iteration begins. A :class:`radarmap.DataError`
        raised by a function concerns its scan alone; iterating the source applies
        ``max_scans`` and ``on_bad_scan`` to them, and a source built on this one (``boreas``)
        can apply its own.

        Yields
        ------
        callable
            ``read() -> Scan``; with ``on_bad_scan: fail``, at most ``expected_scans`` of them.

        Raises
        ------
        DataError
            If the odometry cannot be read or does not link the scans (with ``on_bad_scan:
            skip``, the scans after a gap in it are bad scans instead, each skipped).
        """
        p = self.params
        # skipping bad scans may need scans beyond max_scans to reach it
        files = self._files if p.on_bad_scan == "skip" else self._files[: self.expected_scans]
        stamps = [int(f.stem) for f in files]
        # skipping: scans the odometry does not link to the scans before them are each a bad
        # scan of their own (a file it does not know, every scan after a gap in it)
        unlinked: list[int] | None = [] if p.on_bad_scan == "skip" else None
        if p.poses == "odometry":
            key_times, key_poses, first_key = oxford.scan_keyframes(
                oxford.read_odometry(self._odometry_path), stamps, str(self._odometry_path), unlinked=unlinked)
            linked = np.ones(len(stamps), dtype=bool)
            linked[unlinked or []] = False
            key_of = np.where(linked, first_key + np.cumsum(linked) - 1, -1)
        else:
            # identity: every scan at the one key
            key_times, key_poses, key_of = np.array([stamps[0]]), np.zeros((1, 3)), np.zeros(len(stamps), dtype=int)
        # poses may be extrapolated by up to one scan interval beyond the odometry's ends
        margin = int(np.median(np.diff(key_times))) if key_times.size > 1 else MAX_STAMP_OFFSET_US
        # the map frame is scan 0's sensor at its first azimuth, whether or not scan 0 reads
        anchor = inverse(_pose_at(stamps[0], key_times, key_poses))
        keys = _Keyframes(key_times, key_poses, key_of, margin, anchor)
        for index, (path, stamp) in enumerate(zip(files, stamps)):
            yield functools.partial(self._read_scan, index, path, stamp, keys)

    def _read_scan(self, index: int, path: Path, stamp: int, keys: _Keyframes) -> Scan:
        p = self.params
        key_times, key_poses, margin = keys.times_us, keys.poses, keys.margin_us
        label = str(path)
        if keys.key_of[index] < 0:
            raise DataError(f"{label}: the odometry ({self._odometry_path}) links it to no scan before it (no row with "
                            f"source_radar_timestamp {stamp} chains to the last scan it links); the odometry does "
                            "not cover this scan")
        image = oxford.decode_polar_png(path, encoder_size=p.encoder_size)
        if keys.n_bins is not None and image.counts.shape[1] != keys.n_bins:
            raise DataError(f"{label}: has {image.counts.shape[1]} range bins, expected {keys.n_bins} "
                            "like the scans before it")
        if not image.valid.any():
            raise DataError(f"{label}: no azimuth has the valid flag (byte 10 = 255)")
        keep = image.valid
        times = image.timestamps_us[keep]
        if abs(int(times[0]) - stamp) > MAX_STAMP_OFFSET_US:
            raise DataError(f"{label}: its first azimuth is stamped {times[0]}, {(int(times[0]) - stamp) / 1e6:+.3f} s "
                            "from the file name; expected the file name to be the first azimuth's UNIX time in "
                            "microseconds")
        span = int(times[-1]) - int(times[0])
        if span > MAX_SCAN_SPAN_US:
            late = int(np.argmax(times - times[0] > MAX_SCAN_SPAN_US))         # of the valid rows
            raise DataError(f"{label}: its azimuths span {span / 1e6:.3f} s (row {np.flatnonzero(keep)[late]} is "
                            f"stamped {(int(times[late]) - int(times[0])) / 1e6:+.3f} s from the first); "
                            f"expected one revolution, at most {MAX_SCAN_SPAN_US / 1e6:g} s")
        if p.poses == "odometry" and (times[0] < key_times[0] - margin or times[-1] > key_times[-1] + margin):
            raise DataError(f"{label}: its azimuths ({times[0]} to {times[-1]} µs) lie outside the "
                            f"odometry's poses ({key_times[0]} to {key_times[-1]} µs) by more than one scan; "
                            "the odometry does not cover this scan")
        azimuth_poses = interpolate_poses(times, key_times, key_poses) if p.motion_compensation else None
        # compensated, its pose at its file stamp (the first azimuth); else its own key (mid-scan)
        scan_pose = _pose_at(stamp, key_times, key_poses) if p.motion_compensation else key_poses[keys.key_of[index]]
        scan = Scan(
            power=oxford.counts_to_power(image.counts[keep], p.db_per_count),
            azimuths_rad=oxford.encoder_to_azimuth(image.encoder[keep], p.encoder_size),
            resolution_m=p.resolution_m,
            timestamp_us=stamp,
            pose=Pose2D(*compose(keys.anchor, scan_pose)),
            azimuth_timestamps_us=times,
            azimuth_poses=None if azimuth_poses is None else compose(keys.anchor, azimuth_poses),
            index=index,
            label=label,
        )
        keys.n_bins = image.counts.shape[1]             # the first good scan sets it
        return scan


@dataclass
class _Keyframes:
    """The poses of a log's scans, the map frame (scan 0's) and what its first good scan fixed
    (the bins). ``key_of[i]`` is scan ``i``'s key, -1 for a scan the odometry does not link."""

    times_us: np.ndarray
    poses: np.ndarray
    key_of: np.ndarray
    margin_us: int
    anchor: np.ndarray
    n_bins: int | None = None


def _pose_at(stamp_us: int, key_times_us: np.ndarray, key_poses: np.ndarray) -> np.ndarray:
    """The pose (x, y, yaw) at ``stamp_us``, interpolated along the keys, in the odometry's frame."""
    return interpolate_poses(np.array([stamp_us]), key_times_us, key_poses)[0]
