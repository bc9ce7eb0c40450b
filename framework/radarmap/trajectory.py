"""Planar trajectories: one pose per scan, and the TUM file format that ``evo`` reads.

A TUM trajectory file has one pose per line, ``timestamp_s x y z qx qy qz qw`` (the pose of the
sensor in the map frame, its orientation a unit quaternion), and ``#`` comment lines. radarmap
writes planar poses (z = 0, rotation about z only) and reads any TUM file whose poses are
planar: a tilt above :data:`MAX_TILT_RAD` is refused rather than silently dropped. The height
z is not read: trajectories are compared in the plane (a reference over hills, from GPS/INS, as
evo compares it with every z set to 0).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DataError
from .files import atomic_write
from .se2 import interpolate_poses, wrap_angle

#: A pose's largest roll or pitch (radians) that :func:`read_tum` takes as planar.
MAX_TILT_RAD = 0.05
#: Quaternions further than this from unit norm are refused by :func:`read_tum`.
QUATERNION_NORM_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Trajectory:
    """Timestamped planar poses.

    Attributes
    ----------
    timestamps_s : ndarray of float64, shape (n,)
        Seconds (UNIX time for radarmap's runs), strictly increasing.
    poses : ndarray of float64, shape (n, 3)
        ``[x_m, y_m, yaw_rad]`` of each pose: ``T_map_sensor``.
    """

    timestamps_s: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        t, p = np.asarray(self.timestamps_s, dtype=float), np.asarray(self.poses, dtype=float)
        object.__setattr__(self, "timestamps_s", t)
        object.__setattr__(self, "poses", p)
        if t.ndim != 1 or p.shape != (t.size, 3):
            raise ValueError(f"Trajectory: timestamps_s {t.shape} and poses {p.shape} must be (n,) and (n, 3)")
        if not (np.isfinite(t).all() and np.isfinite(p).all()):
            raise ValueError("Trajectory: timestamps and poses must be finite")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            raise ValueError("Trajectory: timestamps must be strictly increasing")

    def __len__(self) -> int:
        return int(self.timestamps_s.size)


class TrajectoryRecorder:
    """Collects a run's poses, one per scan, in compact arrays (32 bytes a scan)."""

    def __init__(self) -> None:
        self._times = array("d")
        self._poses = array("d")

    def __len__(self) -> int:
        return len(self._times)

    def add(self, timestamp_s: float, pose: np.ndarray) -> None:
        """Record the pose ``[x_m, y_m, yaw_rad]`` at ``timestamp_s``."""
        self._times.append(float(timestamp_s))
        self._poses.extend(float(v) for v in pose)

    def trajectory(self) -> Trajectory:
        """What has been recorded, in time order (poses out of time order, as a replayed log may
        give, are sorted; of equal times the later pose is dropped: :attr:`repeated_times`)."""
        times = np.frombuffer(self._times, dtype=float).copy()
        poses = np.frombuffer(self._poses, dtype=float).reshape(-1, 3).copy()
        order = np.argsort(times, kind="stable")
        times, poses = times[order], poses[order]
        keep = _first_of_equal_times(times)
        return Trajectory(times[keep], poses[keep])

    @property
    def repeated_times(self) -> int:
        """Poses recorded at a time an earlier pose has, which :meth:`trajectory` leaves out."""
        times = np.sort(np.frombuffer(self._times, dtype=float))
        return int(times.size - np.count_nonzero(_first_of_equal_times(times)))

    def state(self) -> dict[str, np.ndarray]:
        """The recorded arrays, for a checkpoint."""
        return {"timestamps_s": np.frombuffer(self._times, dtype=float).copy(),
                "poses": np.frombuffer(self._poses, dtype=float).copy()}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Go back to :meth:`state`'s arrays."""
        self._times = array("d", np.asarray(state["timestamps_s"], dtype=float).tolist())
        self._poses = array("d", np.asarray(state["poses"], dtype=float).ravel().tolist())


def _first_of_equal_times(sorted_times: np.ndarray) -> np.ndarray:
    return np.r_[True, np.diff(sorted_times) > 0] if sorted_times.size else np.zeros(0, bool)


def reference_pose(azimuth_times_us: np.ndarray | None, poses: np.ndarray, timestamp_us: int) -> tuple[float, np.ndarray]:
    """A scan's reference time (mid-revolution) and its pose there.

    Parameters
    ----------
    azimuth_times_us : ndarray of int64, shape (n_azimuths,), or None
        The azimuths' times, where known.
    poses : ndarray, shape (n_azimuths, 3)
        ``T_map_sensor`` of every azimuth (:meth:`radarmap.Scan.poses_per_azimuth`).
    timestamp_us : int
        The scan's own time, used where the azimuths' are unknown.

    Returns
    -------
    timestamp_s : float
        Halfway between the first and the last azimuth's time (to the microsecond), in seconds;
        else ``timestamp_us``.
    pose : ndarray, shape (3,)
        ``[x_m, y_m, yaw_rad]`` interpolated there along the azimuths' poses (the first
        azimuth's, the one at ``timestamp_us``, where their times are unknown).
    """
    poses = np.asarray(poses, dtype=float)
    if azimuth_times_us is None or len(azimuth_times_us) < 2:
        return timestamp_us * 1e-6, poses[0].copy()
    times = np.asarray(azimuth_times_us, dtype=np.int64)
    middle_us = (int(times.min()) + int(times.max())) // 2
    order = np.argsort(times, kind="stable")
    times, poses = times[order], poses[order]
    distinct = np.r_[True, np.diff(times) > 0]
    if distinct.sum() < 2:
        return middle_us * 1e-6, poses[0].copy()
    pose = interpolate_poses(np.array([middle_us]), times[distinct], poses[distinct])[0]
    return middle_us * 1e-6, pose


def yaw_to_quaternion(yaw_rad: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[qx, qy, qz, qw]`` of rotations about z, shape (n, 4)."""
    half = 0.5 * np.asarray(yaw_rad, dtype=float)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)


def write_tum(path: str | Path, trajectory: Trajectory) -> Path:
    """Write ``trajectory`` as a TUM file (atomically: a complete file or none).

    Parameters
    ----------
    path : str or Path
    trajectory : Trajectory

    Returns
    -------
    Path
    """
    path = Path(path)
    q = yaw_to_quaternion(trajectory.poses[:, 2])
    rows = np.column_stack([trajectory.timestamps_s, trajectory.poses[:, :2], np.zeros(len(trajectory)), q])
    lines = ["# timestamp_s x_m y_m z_m qx qy qz qw (T_map_sensor; radarmap, planar)"]
    lines += [f"{r[0]:.6f} " + " ".join(f"{v:.9f}" for v in r[1:]) for r in rows]
    atomic_write(path, lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n", encoding="utf-8"))
    return path


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory file of planar poses.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Trajectory
        Yaw from each quaternion; the poses in the order of their timestamps.

    Raises
    ------
    DataError
        The file is missing or unreadable, a line has not 8 numbers, a value is not finite, a
        quaternion is not of unit norm, a pose is tilted (roll or pitch above
        :data:`MAX_TILT_RAD`) or two poses share a timestamp.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")             # a byte-order mark, as some editors write
    except FileNotFoundError:
        raise DataError(f"{path}: no such trajectory file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read it as a TUM trajectory: {exc}") from exc
    rows, numbers = [], []
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        try:
            values = [float(f) for f in fields]
        except ValueError:
            raise DataError(f"{path}:{number}: expected 8 numbers 'timestamp x y z qx qy qz qw', got {line!r}") from None
        if len(values) != 8:
            raise DataError(f"{path}:{number}: expected 8 numbers 'timestamp x y z qx qy qz qw', got {len(values)}")
        if not all(math.isfinite(v) for v in values):
            raise DataError(f"{path}:{number}: a value is not finite: {line!r}")
        rows.append(values)
        numbers.append(number)
    if not rows:
        raise DataError(f"{path}: holds no pose (a TUM file has a line 'timestamp x y z qx qy qz qw' per pose)")
    data = np.array(rows)
    qx, qy, qz, qw = data[:, 4:8].T
    norm = np.sqrt(qx**2 + qy**2 + qz**2 + qw**2)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE)
    if bad.size:
        raise DataError(f"{path}:{numbers[bad[0]]}: the quaternion has norm {norm[bad[0]]:.6f}, expected 1")
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    roll = np.arctan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx**2 + qy**2))
    pitch = np.arcsin(np.clip(2 * (qw * qy - qz * qx), -1.0, 1.0))
    tilted = np.flatnonzero(np.maximum(np.abs(roll), np.abs(pitch)) > MAX_TILT_RAD)
    if tilted.size:
        i = tilted[0]
        raise DataError(f"{path}:{numbers[i]}: the pose is tilted (roll {math.degrees(roll[i]):.2f} deg, pitch "
                        f"{math.degrees(pitch[i]):.2f} deg); radarmap evaluates planar trajectories only")
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))
    order = np.argsort(data[:, 0], kind="stable")
    times = data[order, 0]
    repeated = np.flatnonzero(np.diff(times) <= 0)
    if repeated.size:
        raise DataError(f"{path}:{numbers[order[repeated[0] + 1]]}: timestamp {float(times[repeated[0]])!r} appears twice")
    return Trajectory(times, np.column_stack([data[order, 1], data[order, 2], wrap_angle(yaw[order])]))


def associate(estimate: Trajectory, reference: Trajectory, max_difference_s: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Pair each estimated pose with the reference pose nearest in time, within ``max_difference_s``.

    Parameters
    ----------
    estimate, reference : Trajectory
    max_difference_s : float
        The largest time difference of a pair (evo's ``max_diff``).

    Returns
    -------
    est_index, ref_index : ndarray of int, shape (m,)
        Matched indices, increasing, each pose used at most once (the nearer of two estimated
        poses keeps a reference pose).
    """
    t_est, t_ref = estimate.timestamps_s, reference.timestamps_s
    right = np.clip(np.searchsorted(t_ref, t_est), 1, max(t_ref.size - 1, 1))
    left = right - 1
    nearest = np.where(np.abs(t_ref[np.minimum(right, t_ref.size - 1)] - t_est) < np.abs(t_ref[left] - t_est),
                       np.minimum(right, t_ref.size - 1), left)
    gap = np.abs(t_ref[nearest] - t_est)
    ok = gap <= max_difference_s
    est_index, ref_index, gap = np.flatnonzero(ok), nearest[ok], gap[ok]
    if est_index.size == 0:
        return est_index, ref_index
    # one estimate per reference pose: the nearest in time
    order = np.lexsort((gap, ref_index))
    first = np.r_[True, np.diff(ref_index[order]) != 0]
    keep = np.sort(order[first])
    return est_index[keep], ref_index[keep]
