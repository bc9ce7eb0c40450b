"""The Oxford Radar RobotCar log format: polar PNG scans and ``gt/radar_odometry.csv``.

A scan is an 8-bit grayscale PNG with one row per azimuth: bytes 0-7 are the azimuth's UNIX
time in microseconds (little-endian int64), bytes 8-9 its encoder count (little-endian uint16,
5600 counts per revolution), byte 10 a valid flag (255), and the remaining bytes the power of
each range bin on the sensor's logarithmic scale (0.5 dB per count by default).

Oxford's sensor frame has x forward, y right and z down, so its encoder angle and its yaw turn
clockwise seen from above. radarmap's frames have z up (x forward, y left): this module
converts at the boundary, negating azimuths, y and yaw (see :func:`oxford_to_radarmap`).
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from ..errors import DataError
from ..files import atomic_write
from ..se2 import compose, interpolate_poses, inverse
from ..types import Scan

METADATA_COLUMNS = 11
ENCODER_SIZE = 5600
#: Range bin size of the Oxford recordings, metres: the Oxford SDK's (the dataset paper quotes 0.0438 m).
RANGE_RESOLUTION_M = 0.0432
VALID = 255
ODOMETRY_COLUMNS = ("source_timestamp", "destination_timestamp", "x", "y", "z", "roll", "pitch", "yaw",
                    "source_radar_timestamp", "destination_radar_timestamp")
_TIMESTAMP_COLUMNS = ("source_timestamp", "destination_timestamp",
                      "source_radar_timestamp", "destination_radar_timestamp")
# Oxford's PNGs are about 0.5 MB; a decoded image larger than this is not a radar scan.
MAX_PIXELS = 64_000_000


@dataclass(frozen=True)
class PolarImage:
    """One decoded Oxford polar scan.

    Attributes
    ----------
    timestamps_us : ndarray of int64, shape (n_azimuths,)
    encoder : ndarray of int64, shape (n_azimuths,)
    valid : ndarray of bool, shape (n_azimuths,)
    counts : ndarray of uint8, shape (n_azimuths, n_bins)
        Power on the sensor's logarithmic scale.
    """

    timestamps_us: np.ndarray
    encoder: np.ndarray
    valid: np.ndarray
    counts: np.ndarray


def read_grayscale_png(path: Path) -> np.ndarray:
    """Read an 8-bit grayscale PNG as it is stored, shape (height, width), dtype uint8.

    Raises
    ------
    DataError
        If the file is missing, not a PNG, not 8-bit grayscale (RGB, 16-bit, palette, ...),
        implausibly large, or cannot be decoded (corrupt or truncated).
    """
    try:
        with Image.open(path) as image:
            if image.format != "PNG":
                raise DataError(f"{path}: is a {image.format} image, expected a PNG")
            if image.mode != "L":
                raise DataError(f"{path}: has image mode {image.mode!r}, expected 8-bit grayscale ('L')")
            if image.width * image.height > MAX_PIXELS:
                raise DataError(f"{path}: is {image.width} x {image.height} pixels, too large for a radar scan")
            image.load()
            pixels = np.asarray(image, dtype=np.uint8)
    except DataError:
        raise
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as exc:
        raise DataError(f"{path}: cannot decode PNG ({exc}); the file is corrupt or truncated") from exc
    return pixels


def scan_files(radar: Path) -> list[Path]:
    """The ``<timestamp>.png`` scans of a log's ``radar/`` folder, in time order.

    Raises
    ------
    DataError
        If a ``.png`` name is not a UNIX timestamp in microseconds.
    """
    files = sorted(Path(radar).glob("*.png"), key=lambda f: (len(f.stem), f.stem))
    bad = [f for f in files if not f.stem.isdigit()]
    if bad:
        raise DataError(f"{bad[0]}: file name is not a UNIX timestamp in microseconds "
                        "(expected radar/<timestamp>.png)")
    return files


def decode_polar_png(path: Path, *, encoder_size: int = ENCODER_SIZE) -> PolarImage:
    """Read and check one Oxford polar PNG.

    Raises
    ------
    DataError
        If the file is missing, not a decodable 8-bit grayscale PNG, too narrow to hold the
        metadata columns, or its valid rows' timestamps or encoder counts are inconsistent.
    """
    pixels = read_grayscale_png(path)
    if pixels.ndim != 2 or pixels.shape[1] <= METADATA_COLUMNS:
        raise DataError(f"{path}: has shape {pixels.shape}, expected rows of {METADATA_COLUMNS} metadata "
                        "bytes followed by range bins")
    meta = np.ascontiguousarray(pixels[:, :METADATA_COLUMNS])
    timestamps = meta[:, 0:8].copy().view("<i8").ravel().astype(np.int64)
    encoder = meta[:, 8:10].copy().view("<u2").ravel().astype(np.int64)
    valid = meta[:, 10] == VALID
    # the rows flagged invalid (a dropped azimuth) are never read: their metadata may be anything
    rows = np.flatnonzero(valid)
    decreasing = np.flatnonzero(np.diff(timestamps[rows]) < 0)
    if decreasing.size:
        raise DataError(f"{path}: azimuth timestamps decrease at row {rows[decreasing[0] + 1]}; expected rising "
                        "per-azimuth UNIX microseconds in bytes 0-7 (is this an Oxford polar scan?)")
    beyond = rows[encoder[rows] >= encoder_size]
    if beyond.size:
        raise DataError(f"{path}: encoder count {encoder[beyond[0]]} at row {beyond[0]} is not below the encoder "
                        f"size {encoder_size}")
    values, counts = np.unique(encoder[rows], return_counts=True)
    if np.any(counts > 1):
        value = int(values[counts > 1][0])
        twice = rows[encoder[rows] == value][:2].tolist()
        raise DataError(f"{path}: encoder count {value} appears at rows {twice[0]} and {twice[1]}; expected one "
                        "azimuth per encoder position within a revolution")
    return PolarImage(timestamps, encoder, valid, pixels[:, METADATA_COLUMNS:])


def encode_polar_png(path: Path, timestamps_us: np.ndarray, encoder: np.ndarray, counts: np.ndarray,
                     valid: np.ndarray | None = None) -> None:
    """Write one Oxford polar PNG (atomically: a temporary file renamed into place).

    Parameters
    ----------
    timestamps_us : ndarray of int, shape (n_azimuths,)
    encoder : ndarray of int, shape (n_azimuths,)
    counts : ndarray of uint8, shape (n_azimuths, n_bins)
    valid : ndarray of bool, shape (n_azimuths,), optional
        Default: all valid.
    """
    n = counts.shape[0]
    meta = np.zeros((n, METADATA_COLUMNS), dtype=np.uint8)
    meta[:, 0:8] = np.asarray(timestamps_us, dtype="<i8").reshape(n, 1).view(np.uint8)
    meta[:, 8:10] = np.asarray(encoder, dtype="<u2").reshape(n, 1).view(np.uint8)
    meta[:, 10] = VALID if valid is None else np.where(valid, VALID, 0)
    image = Image.fromarray(np.hstack([meta, counts.astype(np.uint8)]), mode="L")
    atomic_write(path, lambda tmp: image.save(tmp, format="PNG"))


def counts_to_power(counts: np.ndarray, db_per_count: float) -> np.ndarray:
    """Sensor counts to linear power, ``10 ** (count * db_per_count / 10)``, shape kept."""
    table = 10.0 ** (np.arange(256) * db_per_count / 10.0)
    return table[counts]


def power_to_counts(power: np.ndarray, db_per_count: float) -> np.ndarray:
    """Linear power to sensor counts: rounded, clipped to 0..255 (the sensor's floor and ceiling)."""
    with np.errstate(divide="ignore"):
        db = 10.0 * np.log10(power)
    return np.clip(np.rint(db / db_per_count), 0, 255).astype(np.uint8)


def encoder_to_azimuth(encoder: np.ndarray, encoder_size: int = ENCODER_SIZE) -> np.ndarray:
    """Encoder counts to radarmap azimuths (counter-clockwise, z up), radians."""
    return -2.0 * np.pi * np.asarray(encoder, dtype=float) / encoder_size


def azimuth_to_encoder(azimuth_rad: np.ndarray, encoder_size: int = ENCODER_SIZE) -> np.ndarray:
    """Inverse of :func:`encoder_to_azimuth`, rounded to whole counts."""
    counts = np.rint(np.mod(-np.asarray(azimuth_rad) / (2.0 * np.pi), 1.0) * encoder_size).astype(np.int64)
    return counts % encoder_size


def oxford_to_radarmap(pose_xyyaw: np.ndarray) -> np.ndarray:
    """Convert SE(2) poses ``[x, y, yaw]`` between Oxford's z-down and radarmap's z-up frames.

    The conversion is the reflection ``y -> -y``, so it is its own inverse.
    """
    pose = np.array(pose_xyyaw, dtype=float)
    pose[..., 1:] *= -1.0
    return pose


@dataclass(frozen=True)
class Odometry:
    """Rows of ``gt/radar_odometry.csv`` (SE(2) part), in file order.

    Each row is the pose of the newer (source) scan in the older (destination) scan's frame,
    in Oxford's axes; ``source_timestamp`` and ``destination_timestamp`` are the times the
    poses refer to (mid-scan), the ``*_radar_timestamp`` columns the scans' file names.

    Attributes
    ----------
    source_us, destination_us, source_radar_us, destination_radar_us : ndarray of int64, shape (n,)
    xyyaw : ndarray, shape (n, 3)
    """

    source_us: np.ndarray
    destination_us: np.ndarray
    source_radar_us: np.ndarray
    destination_radar_us: np.ndarray
    xyyaw: np.ndarray


def read_odometry(path: Path) -> Odometry:
    """Read ``radar_odometry.csv``; errors name the file, line and column."""
    try:
        # utf-8-sig: a file saved by a spreadsheet begins with a byte-order mark
        handle = open(path, newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise DataError(f"{path}: no such odometry file") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc}") from exc
    columns = {name: [] for name in ODOMETRY_COLUMNS}
    with handle:
        reader = csv.reader(handle)
        try:
            header = next(reader)
        except StopIteration:
            raise DataError(f"{path}: is empty; expected a header {','.join(ODOMETRY_COLUMNS)}") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise DataError(f"{path}: not a CSV file: {exc}") from exc
        header = [h.strip() for h in header]
        missing = [c for c in ODOMETRY_COLUMNS if c not in header]
        if missing:
            raise DataError(f"{path}: header lacks column(s) {', '.join(missing)}; expected "
                            f"{','.join(ODOMETRY_COLUMNS)}")
        index = {name: header.index(name) for name in ODOMETRY_COLUMNS}
        try:
            for line, row in enumerate(reader, start=2):
                if not row:
                    continue
                for name, i in index.items():
                    try:
                        text = row[i]
                        columns[name].append(int(text) if name in _TIMESTAMP_COLUMNS else float(text))
                    except (IndexError, ValueError):
                        raise DataError(f"{path}:{line}: column {name!r} is {row[i] if i < len(row) else 'missing'!r}, "
                                        f"expected {'an integer timestamp' if name in _TIMESTAMP_COLUMNS else 'a number'}"
                                        ) from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise DataError(f"{path}: malformed CSV: {exc}") from exc
    xyyaw = np.column_stack([columns["x"], columns["y"], columns["yaw"]]) if columns["x"] else np.zeros((0, 3))
    if not np.all(np.isfinite(xyyaw)):
        raise DataError(f"{path}: x, y or yaw contains non-finite values")
    return Odometry(*(np.asarray(columns[c], dtype=np.int64) for c in
                      ("source_timestamp", "destination_timestamp", "source_radar_timestamp",
                       "destination_radar_timestamp")), xyyaw)


def write_odometry(path: Path, odometry: Odometry) -> None:
    """Write ``radar_odometry.csv`` with Oxford's header (z, roll and pitch zero), atomically."""
    def write(tmp: str) -> None:
        with open(tmp, "w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(ODOMETRY_COLUMNS)
            for i in range(odometry.source_us.size):
                x, y, yaw = odometry.xyyaw[i]
                writer.writerow([odometry.source_us[i], odometry.destination_us[i], f"{x:.6f}", f"{y:.6f}",
                                 "0.000000", "0.000000", "0.000000", f"{yaw:.6f}",
                                 odometry.source_radar_us[i], odometry.destination_radar_us[i]])
    atomic_write(path, write)


def write_timestamps(path: Path, timestamps_us: np.ndarray) -> None:
    """Write ``radar.timestamps``: one ``<timestamp> 1`` line per scan."""
    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as handle:
            handle.writelines(f"{int(t)} 1\n" for t in timestamps_us)
    atomic_write(path, write)



def _check_duplicates(odometry: Odometry, where: str) -> None:
    """Reject two rows for one scan that disagree (identical repeats are harmless)."""
    stamps, index, counts = np.unique(odometry.source_radar_us, return_index=True, return_counts=True)
    for stamp in stamps[counts > 1]:
        rows = np.flatnonzero(odometry.source_radar_us == stamp)
        same = np.all(odometry.xyyaw[rows] == odometry.xyyaw[rows[0]]) and np.all(
            odometry.destination_radar_us[rows] == odometry.destination_radar_us[rows[0]])
        if not same:
            raise DataError(f"{where}: rows {rows[0] + 2} and {rows[1] + 2} both give the pose of scan {stamp}, "
                            "with different values")


#: Scans a log may lack between two of its scans that the odometry still links (files missing)
MAX_MISSING_SCANS = 8


def _linking_rows(odometry: Odometry, by_source: dict[int, int], by_destination: dict[int, int], previous: int,
                  stamp: int) -> list[int] | None:
    """The rows that take scan ``previous`` to scan ``stamp``: the one linking them, or a chain
    through at most :data:`MAX_MISSING_SCANS` scans between them; None if there is none."""
    i = by_source.get(stamp)
    if i is not None and odometry.destination_radar_us[i] == previous:
        return [i]
    rows, at = [], previous
    for _ in range(MAX_MISSING_SCANS + 1):
        i = by_destination.get(at)
        if i is None:
            return None
        rows.append(i)
        at = int(odometry.source_radar_us[i])
        if at >= stamp:
            return rows if at == stamp else None
    return None


def scan_keyframes(odometry: Odometry, scan_stamps_us: list[int],
                   where: str, *, unlinked: list[int] | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Chain odometry rows into the poses of consecutive scans, in radarmap's frame.

    The pose of a row refers to its ``source_timestamp`` (mid-scan). Scan 0 is placed at the
    identity; where the odometry also links scan 0 to the scan before it, or the last scan to
    the one after it, those poses are added as keys too, so that per-azimuth interpolation at
    the ends of the log is interpolation rather than extrapolation. Two consecutive scans may be
    linked through scans the log lacks (a file missing: rows to it and from it), up to
    :data:`MAX_MISSING_SCANS` of them; one key per scan of the log either way.

    Parameters
    ----------
    odometry : Odometry
    scan_stamps_us : list of int
        The scans' file timestamps, in order.
    where : str
        The odometry file, for messages.
    unlinked : list of int or None
        None: two scans not linked are an error. A list: a scan not linked to the last scan
        linked before it (a file the odometry does not know, or every scan after a gap in it)
        gets no key and its index is appended; the chain goes on from the last scan linked.

    Returns
    -------
    key_times_us : ndarray of int64, shape (m,)
    key_poses : ndarray, shape (m, 3)
        ``[x_m, y_m, yaw_rad]`` relative to scan 0's reference pose.
    first_scan_key : int
        Index of scan 0's key (1 when a key before it was added, else 0); the linked scans'
        keys follow it in order.

    Raises
    ------
    DataError
        If two consecutive scans are not linked by rows (and ``unlinked`` is None); if no row
        holds the first scan (with ``unlinked`` too: its pose is the map frame).
    """
    _check_duplicates(odometry, where)
    by_source = {int(s): i for i, s in enumerate(odometry.source_radar_us)}
    by_destination = {int(d): i for i, d in enumerate(odometry.destination_radar_us)}
    relative = oxford_to_radarmap(odometry.xyyaw)
    first_known = scan_stamps_us[0] in by_source or scan_stamps_us[0] in by_destination
    if unlinked is not None and len(scan_stamps_us) > 1 and not first_known:
        # skipping cannot mend this one: the map frame is the first scan's
        raise DataError(f"{where}: no row holds the first scan, {scan_stamps_us[0]}, whose pose is the map frame "
                        "(a file the odometry does not know: remove it; or its rows missing)")

    times, poses = [], [np.zeros(3)]
    last_linked = scan_stamps_us[0]
    for index, stamp in enumerate(scan_stamps_us[1:], start=1):
        rows = _linking_rows(odometry, by_source, by_destination, last_linked, stamp)
        if rows is None:
            if unlinked is not None:
                unlinked.append(index)
                continue
            raise DataError(f"{where}: no row links scan {last_linked} to scan {stamp} (expected a row with "
                            f"source_radar_timestamp {stamp} and destination_radar_timestamp {last_linked}, or a "
                            f"chain of rows through at most {MAX_MISSING_SCANS} scans between them); the odometry "
                            "does not cover this log")
        if not times:
            times.append(int(odometry.destination_us[rows[0]]))
        step = relative[rows[0]]
        for i in rows[1:]:
            step = compose(step, relative[i])
        # one key per scan (a missing scan's pose is not a key: the scans' keys stay in step)
        times.append(int(odometry.source_us[rows[-1]]))
        poses.append(compose(poses[-1], step))
        last_linked = stamp
    first = by_source.get(scan_stamps_us[0])
    after = by_destination.get(last_linked)
    if not times:
        # a single scan linked: it defines the map frame, whatever the odometry holds; its key at
        # its own mid-scan time, as the rows into and out of it give it
        if first is not None:
            times.append(int(odometry.source_us[first]))
        elif after is not None:
            times.append(int(odometry.destination_us[after]))
        else:
            times.append(int(scan_stamps_us[0]))
    first_scan_key = 0
    if first is not None:
        times.insert(0, int(odometry.destination_us[first]))
        poses.insert(0, compose(poses[0], inverse(relative[first])))
        first_scan_key = 1
    if after is not None:
        times.append(int(odometry.source_us[after]))
        poses.append(compose(poses[-1], relative[after]))
    key_times = np.asarray(times, dtype=np.int64)
    if np.any(np.diff(key_times) <= 0):
        raise DataError(f"{where}: odometry timestamps of consecutive scans do not increase")
    return key_times, np.asarray(poses), first_scan_key


def write_log(scans: Iterable[Scan], directory: Path, *, db_per_count: float = 0.5,
              encoder_size: int = ENCODER_SIZE) -> int:
    """Write scans as an Oxford log: ``radar/<t>.png``, ``radar.timestamps``, ``gt/radar_odometry.csv``.

    Power is quantised to 8-bit counts of ``db_per_count`` (as the sensor does). Each scan's
    reference pose is its pose at mid-scan (interpolated from its azimuth poses); the odometry
    rows link consecutive scans in Oxford's axes, so :func:`scan_keyframes` recovers them.

    Parameters
    ----------
    scans : iterable of Scan
        Scans with azimuth timestamps, in time order.
    directory : Path
        An existing folder; ``radar/`` and ``gt/`` are created in it.

    Returns
    -------
    int
        The number of scans written.
    """
    directory = Path(directory)
    (directory / "radar").mkdir(parents=True, exist_ok=True)
    (directory / "gt").mkdir(exist_ok=True)
    stamps, mid_times, mid_poses = [], [], []
    for scan in scans:
        if scan.azimuth_timestamps_us is None:
            raise DataError(f"{scan.label or f'scan {scan.index}'}: has no azimuth timestamps, which the "
                            "Oxford format stores per row")
        times = np.asarray(scan.azimuth_timestamps_us, dtype=np.int64)
        encoders = azimuth_to_encoder(scan.azimuths_rad, encoder_size)
        if np.unique(encoders).size < encoders.size:
            raise DataError(f"{scan.label or f'scan {scan.index}'}: its {encoders.size} azimuths fall on "
                            f"{np.unique(encoders).size} distinct encoder counts of {encoder_size} a turn; the "
                            "Oxford format places rows by their count (expected fewer azimuths than counts, "
                            "each on a count of its own)")
        encode_polar_png(directory / "radar" / f"{scan.timestamp_us}.png", times, encoders,
                         power_to_counts(scan.power, db_per_count))
        mid = int(np.rint(times.mean()))
        poses = scan.poses_per_azimuth()
        order = np.argsort(times, kind="stable")
        if np.unique(times).size > 1:
            unique_times, first = np.unique(times[order], return_index=True)
            mid_pose = interpolate_poses(np.array([mid]), unique_times, poses[order][first])[0]
        else:
            mid_pose = poses[0]
        stamps.append(scan.timestamp_us)
        mid_times.append(mid)
        mid_poses.append(mid_pose)
    if not stamps:
        raise DataError("the source yielded no scans to write")
    relative = [oxford_to_radarmap(compose(inverse(a), b)) for a, b in zip(mid_poses, mid_poses[1:])]
    odometry = Odometry(
        source_us=np.asarray(mid_times[1:], dtype=np.int64),
        destination_us=np.asarray(mid_times[:-1], dtype=np.int64),
        source_radar_us=np.asarray(stamps[1:], dtype=np.int64),
        destination_radar_us=np.asarray(stamps[:-1], dtype=np.int64),
        xyyaw=np.asarray(relative).reshape(-1, 3),
    )
    write_odometry(directory / "gt" / "radar_odometry.csv", odometry)
    write_timestamps(directory / "radar.timestamps", np.asarray(stamps))
    return len(stamps)
