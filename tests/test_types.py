"""Validation of the data passed between stages: bad input is a clear error naming the scan."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import make_scan

from radarmap import DataError, GridSpec, OccupancyMap, ParameterError, Pose2D, Scan


def test_scan_rejects_bad_power_with_where_and_what():
    power = np.ones((4, 10))
    power[2, 7] = np.nan
    with pytest.raises(DataError, match=r"^radar/1\.png: power is nan at azimuth 2, bin 7 \(1 such bins\); "
                                        "expected finite linear power$"):
        make_scan(power, label="radar/1.png")
    power[2, 7] = -0.5
    with pytest.raises(DataError, match=r"scan 3: power is negative \(-0\.5\) at azimuth 2, bin 7"):
        make_scan(power, index=3)
    with pytest.raises(DataError, match=r"power must be a 2-D array"):
        make_scan(np.ones(10)[None][0:1].reshape(1, 1, 10))
    with pytest.raises(DataError, match=r"power must be floating point"):
        Scan(np.ones((2, 3), dtype=np.uint8), np.zeros(2), 1.0, 0, Pose2D())


def test_scan_rejects_inconsistent_shapes():
    with pytest.raises(DataError, match=r"azimuths_rad has shape \(3,\), expected \(4,\) to match power \(4, 10\)"):
        make_scan(np.ones((4, 10)), azimuths_rad=np.zeros(3))
    with pytest.raises(DataError, match=r"azimuth_poses has shape \(4, 2\), expected \(4, 3\)"):
        make_scan(np.ones((4, 10)), azimuth_poses=np.zeros((4, 2)))
    with pytest.raises(DataError, match=r"resolution_m must be a positive number"):
        make_scan(np.ones((4, 10)), resolution_m=0.0)


def test_scan_geometry():
    scan = make_scan(np.ones((3, 4)), resolution_m=0.5, pose=Pose2D(1.0, 2.0, 0.3))
    np.testing.assert_allclose(scan.ranges_m, [0.25, 0.75, 1.25, 1.75])
    np.testing.assert_allclose(scan.poses_per_azimuth(), np.tile([1.0, 2.0, 0.3], (3, 1)))


def test_grid_spec():
    grid = GridSpec(resolution_m=0.3, size_m=(1.0, 0.6))
    assert grid.shape == (2, 4)             # ceil: the grid covers at least size_m
    assert grid.origin_m == (-0.5, -0.3)    # centred on the map origin by default
    x, y = grid.cell_centres()
    np.testing.assert_allclose(x, -0.5 + 0.3 * (np.arange(4) + 0.5))
    assert GridSpec(resolution_m=0.25, size_m=(10.0, 10.0)).shape == (40, 40)
    with pytest.raises(ParameterError, match="size_m: must be positive"):
        GridSpec(size_m=(0.0, 1.0))


def test_occupancy_map_checks_layer_shapes():
    grid = GridSpec(resolution_m=1.0, size_m=(3.0, 2.0))
    with pytest.raises(ValueError, match=r"OccupancyMap.variance has shape \(3, 2\), expected \(2, 3\)"):
        OccupancyMap(grid, np.zeros((2, 3)), np.zeros((3, 2)), np.zeros((2, 3)), "x")
