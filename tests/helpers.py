"""Helpers shared by the tests."""

from __future__ import annotations

import numpy as np

import radarmap


def make_scan(power: np.ndarray, *, resolution_m: float = 1.0, azimuths_rad: np.ndarray | None = None,
              pose: radarmap.Pose2D = radarmap.Pose2D(), **kwargs) -> radarmap.Scan:
    """A scan with evenly spaced azimuths unless given."""
    n_az = power.shape[0]
    if azimuths_rad is None:
        azimuths_rad = 2.0 * np.pi * np.arange(n_az) / n_az
    return radarmap.Scan(power=np.asarray(power, dtype=float), azimuths_rad=np.asarray(azimuths_rad, dtype=float),
                         resolution_m=resolution_m, timestamp_us=0, pose=pose, **kwargs)


class Observer:
    """An observer that does nothing: tests override the events they watch."""

    name = "observer"

    def run_started(self, info) -> None:
        pass

    def scan_done(self, step) -> None:
        pass

    def run_finished(self, summary) -> None:
        pass
