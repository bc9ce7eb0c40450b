"""How radarmap's reading of the Oxford conventions was checked: scan-to-scan alignment.

Strong returns (above 30 dB, within 80 m) of the 11 real Oxford scans are placed in the map
frame under several readings of the data's conventions. For every pair of scans at least three
apart (0.75 s, 5 to 8 m of driving), the median distance from each return of the later scan to
the nearest return of the earlier one says how well the walls seen twice coincide; the table
gives the mean over the pairs. Run from the repository root:

    python examples/oxford_conventions.py [path/to/oxford-radar-robotcar-tiny]
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

import radarmap
from radarmap.formats import oxford
from radarmap.geometry import bin_positions, compose, interpolate_poses, inverse
from radarmap.metrics import alignment_distance

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "oxford-radar-robotcar-tiny"
STRONG_DB = 30.0
RADIUS_M = 80.0


def strong_points(scan: radarmap.Scan) -> np.ndarray:
    points = bin_positions(scan, 10.0 * np.log10(scan.power) > STRONG_DB)
    return points[np.hypot(points[:, 0], points[:, 1]) < RADIUS_M]


def mirrored(scan: radarmap.Scan) -> radarmap.Scan:
    """The other relative convention: odometry y and yaw taken with the opposite sign."""
    poses = scan.poses_per_azimuth() * np.array([1.0, -1.0, -1.0])
    return dataclasses.replace(scan, azimuth_poses=poses)


def keyed_at_scan_start(scans: list[radarmap.Scan], path: Path) -> list[radarmap.Scan]:
    """Poses taken to refer to each scan's first azimuth rather than to mid-scan."""
    odometry = oxford.read_odometry(path / "gt" / "radar_odometry.csv")
    odometry = dataclasses.replace(odometry, source_us=odometry.source_radar_us,
                                   destination_us=odometry.destination_radar_us)
    times, keys, _ = oxford.scan_keyframes(odometry, [s.timestamp_us for s in scans], "odometry")
    anchor = inverse(interpolate_poses(np.array([scans[0].timestamp_us]), times, keys)[0])
    return [dataclasses.replace(s, azimuth_poses=compose(anchor, interpolate_poses(s.azimuth_timestamps_us, times, keys)))
            for s in scans]


def readings(path: Path) -> dict[str, list[radarmap.Scan]]:
    compensated = list(radarmap.create("source", {"type": "oxford", "path": str(path)}))
    rigid = list(radarmap.create("source", {"type": "oxford", "path": str(path), "motion_compensation": False}))
    return {
        "as implemented (mid-scan poses, motion compensated)": compensated,
        "odometry y and yaw mirrored": [mirrored(s) for s in compensated],
        "no motion compensation": rigid,
        "poses at each scan's first azimuth": keyed_at_scan_start(compensated, path),
    }


def pair_distances(path: Path = DEFAULT, min_gap: int = 3) -> dict[str, np.ndarray]:
    """Per reading, the alignment distance of every pair of scans at least ``min_gap`` apart."""
    results = {}
    for name, scans in readings(path).items():
        points = [strong_points(s) for s in scans]
        pairs = [(i, j) for i in range(len(scans)) for j in range(i + min_gap, len(scans))]
        results[name] = np.array([alignment_distance(points[i], points[j]) for i, j in pairs])
    return results


def main(path: Path = DEFAULT) -> dict[str, float]:
    return {name: float(d.mean()) for name, d in pair_distances(path).items()}


if __name__ == "__main__":
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT
    print("| reading of the conventions | alignment of scans 3 or more apart (m) |")
    print("|---|---|")
    for name, distance in main(folder).items():
        print(f"| {name} | {distance:.3f} |")
