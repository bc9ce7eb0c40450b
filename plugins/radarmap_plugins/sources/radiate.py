"""The ``radiate`` source: RADIATE ``Navtech_Polar`` scans (Navtech CTS350-X at 100 m range).

A RADIATE sequence folder holds ``Navtech_Polar/NNNNNN.png``, one 8-bit grayscale image per
scan with one row per range bin (row 0 nearest) and one column per azimuth (400), and
``Navtech_Polar.txt``, one line ``Frame: NNNNNN Time: <seconds>.<nanoseconds>`` per scan. The
nanoseconds are printed without zero padding (``.44660272`` is 44 660 272 ns), so the time
is read as two integers, never as a float.

The images carry no per-azimuth metadata: column ``j`` is taken to be the encoder position
``j / 400`` of a turn, measured as the ``oxford`` source measures the encoder of the same
Navtech model: clockwise seen from above, from the sensor's x axis (column 0 looks straight
ahead). In radarmap's frame (z up, counter-clockwise) that is ``-2 pi j / 400``. RADIATE does
not document the rotation direction; it is assumed, not measured.

The frame time is taken as column 0's time; the other columns are spread over one revolution
at the scan rate. The frame times jitter (233 to 256 ms apart in the sample, median 247.5 ms),
so the last azimuths of a scan may be stamped after the next frame's time. RADIATE's GPS/IMU
samples do not overlap the radar in time, so the sensor is held at the map origin
(``poses: identity``): on a moving vehicle a map of several scans repeats every return along
the path, once per scan.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np

from radarmap import BuildContext, ConfigError, DataError, Pose2D, Scan, ScanSource, SourceParams, check_range
from radarmap.formats import oxford
from radarmap_plugins.navtech.counts import NavtechCounts

AZIMUTHS = 400
SCANS_FOLDER = "Navtech_Polar"
TIMES_FILE = "Navtech_Polar.txt"
_TIME_LINE = re.compile(r"Frame:\s*(\d+)\s+Time:\s*(\d+)\.(\d{1,9})")
_LINE_FORMAT = "'Frame: NNNNNN Time: <seconds>.<nanoseconds>'"


@dataclass(frozen=True)
class FrameTimes:
    """The lines of ``Navtech_Polar.txt``, in frame order.

    Attributes
    ----------
    frames : ndarray of int64, shape (n,)
        Frame numbers, strictly increasing.
    times_ns : ndarray of int64, shape (n,)
        UNIX time of each frame in nanoseconds, strictly increasing.
    """

    frames: np.ndarray
    times_ns: np.ndarray

    def spacing_ns(self) -> np.ndarray:
        """Time between frames whose numbers are consecutive (a dropped frame leaves a gap)."""
        consecutive = np.diff(self.frames) == 1
        return np.diff(self.times_ns)[consecutive]


def frame_files(folder: Path) -> list[tuple[int, Path]]:
    """The ``NNNNNN.png`` scans of ``folder`` with their frame numbers, in frame order.

    Raises
    ------
    DataError
        If a ``.png`` name is not a frame number, or two names give the same frame.
    """
    numbered = []
    for path in folder.glob("*.png"):
        if not (path.stem.isascii() and path.stem.isdigit()):
            raise DataError(f"{path}: file name is not a frame number (expected {SCANS_FOLDER}/NNNNNN.png)")
        numbered.append((int(path.stem), path))
    numbered.sort()
    for (frame, first), (next_frame, second) in zip(numbered, numbered[1:]):
        if frame == next_frame:
            raise DataError(f"{second}: is frame {frame:06d} like {first.name}; expected one file per frame")
    return numbered


def _seconds(time_ns: int) -> str:
    return f"{time_ns // 10**9}.{time_ns % 10**9:09d} s"


def read_frame_times(path: Path) -> FrameTimes:
    """Read ``Navtech_Polar.txt``; errors name the file, the line and the field.

    Raises
    ------
    DataError
        If the file is missing or unreadable, a line is not ``Frame: NNNNNN Time: s.ns``, a
        frame appears twice, or the times do not rise with the frame number.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(f"{path}: no such file; expected one {_LINE_FORMAT} line per scan") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read: {exc}") from exc
    seen: dict[int, int] = {}
    rows = []
    for line, content in enumerate(text.splitlines(), start=1):
        if not content.strip():
            continue
        match = _TIME_LINE.fullmatch(content.strip())
        if match is None:
            raise DataError(f"{path}:{line}: expected {_LINE_FORMAT}, got {content.strip()[:80]!r}")
        frame, seconds, nanoseconds = (int(g) for g in match.groups())
        if frame in seen:
            raise DataError(f"{path}:{line}: frame {frame:06d} is listed again (first on line {seen[frame]})")
        seen[frame] = line
        rows.append((frame, seconds * 10**9 + nanoseconds, line))
    if not rows:
        raise DataError(f"{path}: is empty; expected one {_LINE_FORMAT} line per scan")
    frames, times_ns, lines = (np.array(column, dtype=np.int64) for column in zip(*sorted(rows)))
    backwards = np.flatnonzero(np.diff(times_ns) <= 0)
    if backwards.size:
        i = backwards[0]
        raise DataError(f"{path}:{lines[i + 1]}: Time of frame {frames[i + 1]:06d} ({_seconds(times_ns[i + 1])}) "
                        f"is not after that of frame {frames[i]:06d} ({_seconds(times_ns[i])}, line "
                        f"{lines[i]}); expected times rising with the frame number")
    return FrameTimes(frames, times_ns)


def azimuth_times_us(time_ns: int, period_ns: int, n_azimuths: int) -> np.ndarray:
    """Times of a scan's azimuths, spread evenly over one revolution from ``time_ns``.

    Parameters
    ----------
    time_ns : int
        UNIX time of azimuth 0, nanoseconds.
    period_ns : int
        Duration of one revolution, nanoseconds.
    n_azimuths : int

    Returns
    -------
    ndarray of int64, shape (n_azimuths,)
        UNIX microseconds (truncated): azimuth ``j`` at ``time_ns + j * period_ns / n_azimuths``.
    """
    return (time_ns + np.arange(n_azimuths, dtype=np.int64) * period_ns // n_azimuths) // 1000


class RadiateSource(ScanSource):
    """Read a RADIATE sequence's ``Navtech_Polar/NNNNNN.png`` scans with ``Navtech_Polar.txt`` times.

    Each image is transposed to one row per azimuth and its counts are converted to linear
    power at ``db_per_count``. Azimuth ``j`` is ``-2 pi j / 400`` (see the module docstring for
    the convention). The sensor is held at the map origin: RADIATE has no radar-synchronised
    poses.
    """

    name: ClassVar[str] = "radiate"

    @dataclass(frozen=True, kw_only=True)
    class Params(NavtechCounts, SourceParams):
        """
        Attributes
        ----------
        path : Path
            The sequence folder, holding ``Navtech_Polar/`` and ``Navtech_Polar.txt``.
        resolution_m : float
            Range bin size (RADIATE's ``range_res``; the sensor specification says 0.175 m).
        db_per_count : float
            Scale of the 8-bit power values.
        scan_rate_hz : float or None
            Revolutions per second, for the azimuths' times; None: the median time between
            consecutive frames of ``Navtech_Polar.txt`` (about 4 Hz).
        poses : "identity"
            The sensor held at the map origin (the only choice: see the module docstring).
        """

        path: Path
        resolution_m: float = 0.173611
        scan_rate_hz: float | None = None
        poses: Literal["identity"] = "identity"

        def __post_init__(self) -> None:
            super().__post_init__()
            check_range("resolution_m", self.resolution_m, low=0.0, low_open=True)
            if self.scan_rate_hz is not None:
                check_range("scan_rate_hz", self.scan_rate_hz, low=0.0, high=1000.0, low_open=True)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        super().__init__(params, context=context)
        folder = params.path / SCANS_FOLDER
        if not params.path.is_dir():
            raise ConfigError(f"source.path: {params.path} is not a folder; expected a RADIATE sequence with "
                              f"{SCANS_FOLDER}/ and {TIMES_FILE} (give it with --set source.path=DIR)")
        if not folder.is_dir():
            raise ConfigError(f"source.path: {params.path} has no {SCANS_FOLDER}/ folder of polar PNG scans")
        numbered = frame_files(folder)
        if not numbered:
            raise ConfigError(f"source.path: {folder} holds no .png scans")
        times_path = params.path / TIMES_FILE
        times = read_frame_times(times_path)
        listed = set(times.frames.tolist())
        for frame, path in numbered:
            if frame not in listed:
                raise DataError(f"{path}: frame {frame:06d} has no line in {times_path}; expected "
                                f"'Frame: {frame:06d} Time: <seconds>.<nanoseconds>'")
        self._files = [path for _, path in numbered]
        self._times_ns = times.times_ns[np.searchsorted(times.frames, [frame for frame, _ in numbered])]
        if params.scan_rate_hz is not None:
            self._period_ns = round(1e9 / params.scan_rate_hz)
        elif times.spacing_ns().size:
            self._period_ns = int(np.median(times.spacing_ns()))
        else:
            raise ConfigError(f"source.scan_rate_hz: {times_path} has no two consecutive frames to take the "
                              "scan period from; give the scan rate (RADIATE: 4)")

    def _available_scans(self) -> int:
        return len(self._files)

    def describe(self) -> str:
        return (f"radiate: {self.params.path} ({self.expected_scans} of {len(self._files)} scans, "
                f"{1e9 / self._period_ns:.3f} Hz)")

    def _scans(self) -> Iterator[Callable[[], Scan]]:
        # with on_bad_scan: skip, max_scans good scans may take more files than that
        count = len(self._files) if self.params.on_bad_scan == "skip" else self.expected_scans
        self._n_bins = None
        for index, (path, time_ns) in enumerate(zip(self._files[:count], self._times_ns)):
            yield functools.partial(self._read_scan, index, path, int(time_ns))

    def _read_scan(self, index: int, path: Path, time_ns: int) -> Scan:
        p = self.params
        counts = oxford.read_grayscale_png(path)
        if counts.shape[1] != AZIMUTHS:
            raise DataError(f"{path}: has shape {counts.shape}, expected {AZIMUTHS} columns (azimuths) of "
                            "range bins (a RADIATE polar image is range-bin rows x 400 azimuth columns)")
        if self._n_bins is not None and counts.shape[0] != self._n_bins:
            raise DataError(f"{path}: has {counts.shape[0]} range bins (rows), expected {self._n_bins} like the "
                            "scans before it")
        self._n_bins = counts.shape[0]
        return Scan(
            power=oxford.counts_to_power(counts.T, p.db_per_count),
            azimuths_rad=oxford.encoder_to_azimuth(np.arange(AZIMUTHS), AZIMUTHS),
            resolution_m=p.resolution_m,
            timestamp_us=time_ns // 1000,
            pose=Pose2D(),
            azimuth_timestamps_us=azimuth_times_us(time_ns, self._period_ns, AZIMUTHS),
            index=index,
            label=str(path),
        )
