"""The ``boreas`` source: Boreas ``radar/<timestamp>.png`` scans (Navtech CIR204-H, then CIR304-H).

Boreas stores its scans in the Oxford row layout (:mod:`radarmap.formats.oxford`): per row the
azimuth's UNIX microseconds, its encoder count (5600 per turn), a valid flag, then the 8-bit
bins. So the scans are read by the ``oxford`` source, with what differs for Boreas on top:

- The radar was replaced on 2021-09-21, so the range bin size follows each file name's time:
  0.0596 m before UNIX time 1632182400, 0.04381 m from then on.
- ``applanix/radar_poses.csv`` is not read (its columns are not documented in the project's
  notes), so the sensor is held at the map origin.
- A scan may not start before the previous one ended.

As in the ``oxford`` source, every row keeps its own encoder angle (the CIR204-H's azimuths
are not evenly spaced), taken as clockwise seen from above and negated into radarmap's z-up
frame; no Boreas scan was available here to check that on data. Bins are passed on as stored
(no near-range blanking).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

from radarmap import BuildContext, ConfigError, DataError, Scan, ScanSource, SourceParams, check_range
from radarmap_plugins.navtech.counts import EncoderCounts

from .oxford import OxfordSource

#: UNIX time (µs) from which Boreas scans come from the CIR304-H (2021-09-21 00:00 UTC).
CIR304_FROM_US = 1_632_182_400_000_000
CIR204_RESOLUTION_M = 0.0596
CIR304_RESOLUTION_M = 0.04381


def resolution_for(stamp_us: int) -> float:
    """Range bin size (m) of the Boreas radar in use at UNIX time ``stamp_us`` (µs)."""
    return CIR204_RESOLUTION_M if stamp_us < CIR304_FROM_US else CIR304_RESOLUTION_M


class BoreasSource(ScanSource):
    """Read ``radar/<timestamp>.png`` scans in time order, with the sensor held at the map origin.

    Power counts are converted to linear power at ``db_per_count``; rows without the valid
    flag are dropped.
    """

    name: ClassVar[str] = "boreas"

    @dataclass(frozen=True, kw_only=True)
    class Params(EncoderCounts, SourceParams):
        """
        Attributes
        ----------
        path : Path
            The sequence folder, holding ``radar/``.
        resolution_m : float or None
            Range bin size; None: by each file name's time, 0.0596 m (CIR204-H) before UNIX
            time 1632182400 and 0.04381 m (CIR304-H) from then on.
        db_per_count : float
            Scale of the 8-bit power values.
        encoder_size : int
            Encoder counts per revolution.
        poses : "identity"
            The sensor held at the map origin (the only choice: see the module docstring).
        """

        path: Path
        resolution_m: float | None = None
        poses: Literal["identity"] = "identity"

        def __post_init__(self) -> None:
            super().__post_init__()
            if self.resolution_m is not None:
                check_range("resolution_m", self.resolution_m, low=0.0, low_open=True)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        super().__init__(params, context=context)
        if not params.path.is_dir():
            raise ConfigError(f"source.path: {params.path} is not a folder; expected a Boreas sequence with "
                              "radar/ (give it with --set source.path=DIR)")
        if not (params.path / "radar").is_dir():
            raise ConfigError(f"source.path: {params.path} has no radar/ folder of polar PNG scans")
        # an automatic resolution is set per scan in _read_scan
        fixed_resolution_m = CIR204_RESOLUTION_M if params.resolution_m is None else params.resolution_m
        self._reader = OxfordSource(OxfordSource.Params(
            path=params.path, resolution_m=fixed_resolution_m, db_per_count=params.db_per_count,
            encoder_size=params.encoder_size, poses="identity", motion_compensation=False), context=context)

    def _available_scans(self) -> int:
        return self._reader.expected_scans

    def describe(self) -> str:
        return f"boreas: {self.params.path} ({self.expected_scans} of {self._available_scans()} scans)"

    def _scans(self) -> Iterator[Callable[[], Scan]]:
        self._previous_end_us = None
        # the reader's per-scan functions, so that on_bad_scan and max_scans apply here
        for read in self._reader.scan_readers():
            yield functools.partial(self._read_scan, read)

    def _read_scan(self, read: Callable[[], Scan]) -> Scan:
        scan = read()
        first_us = int(scan.azimuth_timestamps_us[0])
        if self._previous_end_us is not None and first_us < self._previous_end_us:
            raise DataError(f"{scan.label}: its first azimuth is stamped {first_us}, before the last azimuth of "
                            f"the scan before it ({self._previous_end_us}); expected scans in time order")
        self._previous_end_us = int(scan.azimuth_timestamps_us[-1])
        if self.params.resolution_m is None:
            scan = dataclasses.replace(scan, resolution_m=resolution_for(scan.timestamp_us))
        return scan
