"""``odometry: kiss_icp``: the off-the-shelf choice, kiss-icp (Vizzo et al., RA-L 2023; the PyPI
package ``kiss-icp``, ``pip install 'radarmap[kiss]'``), fed the same k strongest returns as
``cfear`` as a flat 3-D cloud (z = 0), each return stamped with its azimuth's time within the
revolution for kiss-icp's deskewing.

kiss-icp puts a frame's pose at the time of its latest point; the pose given to the scan is
moved back to mid-revolution (the scan's reference time) along kiss-icp's own last motion, and
the azimuths' poses are spread along that motion. kiss-icp's map cannot be checkpointed: a run
with it cannot be resumed (it says so).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from radarmap import BuildContext, DataError, Scan, check_range
from radarmap.se2 import compose, inverse, se2_exp, se2_log

from .cfear import poses_along, reference_time
from .surfaces import k_strongest

PACKAGE, EXTRA = "kiss-icp", "kiss"


def _planar(matrix: np.ndarray) -> np.ndarray:
    """``[x_m, y_m, yaw_rad]`` of a 4 x 4 pose (its rotation about z)."""
    return np.array([matrix[0, 3], matrix[1, 3], math.atan2(matrix[1, 0], matrix[0, 0])])


class KissIcp:
    """kiss-icp's odometry on the scan's k strongest returns."""

    name: ClassVar[str] = "kiss_icp"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        k, z_min_db, min_range_m
            The returns, as ``cfear`` takes them.
        max_range_m : float
            kiss-icp's ``max_range``; its voxel size is 1/100 of it unless given.
        voxel_size_m : float or None
        deskew : bool
            kiss-icp's motion compensation (on each return's time within the revolution).
        initial_threshold_m : float
            kiss-icp's first correspondence threshold.
        """

        k: int = 12
        z_min_db: float = 30.0
        min_range_m: float = 2.5
        max_range_m: float = 100.0
        voxel_size_m: float | None = None
        deskew: bool = True
        initial_threshold_m: float = 2.0

        def __post_init__(self) -> None:
            check_range("k", self.k, low=1, high=10_000)
            check_range("min_range_m", self.min_range_m, low=0.0)
            check_range("max_range_m", self.max_range_m, low=self.min_range_m, low_open=True)
            if self.voxel_size_m is not None:
                check_range("voxel_size_m", self.voxel_size_m, low=0.0, low_open=True)
            check_range("initial_threshold_m", self.initial_threshold_m, low=0.0, low_open=True)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP

        self.params = params
        config = KISSConfig()
        config.data.max_range, config.data.min_range = params.max_range_m, params.min_range_m
        config.data.deskew = params.deskew
        config.mapping.voxel_size = params.voxel_size_m or params.max_range_m / 100.0
        config.adaptive_threshold.initial_threshold = params.initial_threshold_m
        config.registration.max_num_threads = 1
        self._kiss = KissICP(config)
        self._first_mid: np.ndarray | None = None
        self._last_reference_us: int | None = None
        self.counts = {"scans": 0, "empty": 0}

    def estimate(self, scan: Scan) -> Scan:
        """The scan with kiss-icp's poses, in the frame of the first scan's mid-revolution pose.

        Parameters
        ----------
        scan : Scan

        Returns
        -------
        Scan
        """
        p = self.params
        self.counts["scans"] += 1
        reference_us, dt_s = reference_time(scan)
        # the k strongest within kiss-icp's range: beyond it, its preprocessing would drop them
        # after they took the places of returns it keeps (and an emptied cloud went uncounted)
        inside = int(np.searchsorted(scan.ranges_m, p.max_range_m, side="left"))
        azimuth, bins, _ = k_strongest(scan.power[:, :inside], scan.ranges_m[:inside], p.k, p.z_min_db, p.min_range_m)
        angle, r = scan.azimuths_rad[azimuth], scan.ranges_m[bins]
        cloud = np.column_stack([r * np.cos(angle), r * np.sin(angle), np.zeros(len(r))])
        # kiss-icp scales the stamps to [0, 1] itself, and its pose is at the latest of them; equal
        # stamps (no azimuth times, or the returns on one azimuth) would divide 0 by 0 in its
        # C++ deskewing and abort the process: then no stamps, and no deskewing
        distinct = dt_s is not None and len(azimuth) > 1 and np.ptp(dt_s[azimuth]) > 0
        stamps = dt_s[azimuth] if distinct else np.zeros(0)
        latest_s = float(dt_s[azimuth].max()) if distinct else 0.0
        interval_s = ((reference_us - self._last_reference_us) * 1e-6 if self._last_reference_us is not None
                      else (float(np.ptp(dt_s)) if dt_s is not None else 0.0))
        if len(cloud) == 0:
            self.counts["empty"] += 1          # kiss-icp keeps its last pose and motion
        else:
            self._kiss.register_frame(cloud, stamps)
        self._last_reference_us = reference_us
        velocity = se2_log(_planar(self._kiss.last_delta)) / interval_s if interval_s > 0 else np.zeros(3)
        mid = compose(_planar(self._kiss.last_pose), se2_exp(-latest_s * velocity))
        if self._first_mid is None:
            self._first_mid = mid
        pose = compose(inverse(self._first_mid), mid)
        out = copy.copy(scan)
        for name, value in poses_along(pose, velocity, reference_us, dt_s, scan.timestamp_us).items():
            object.__setattr__(out, name, value)
        return out

    def resume_refusal(self) -> str:
        return "odometry kiss_icp cannot resume a run: kiss-icp's map lives in its C++ core, which is not saved"

    def checkpoint_state(self) -> dict[str, Any]:
        """kiss-icp's map lives in its C++ core, which cannot be saved: only the counts are."""
        return {"scans": self.counts["scans"]}

    def restore_state(self, state: dict[str, Any]) -> None:
        """Refuse to resume after the first scan: kiss-icp would start again from an empty map
        at the identity, and every later pose would be in another frame."""
        if int(state.get("scans", 0)) > 0:
            raise DataError("odometry kiss_icp cannot resume a run: kiss-icp's map is not saved in "
                            "checkpoints; run it again from the start")

    def report(self) -> dict[str, Any]:
        """Scans, and scans without a return above ``z_min_db`` (kiss-icp then keeps its pose)."""
        return dict(self.counts)
