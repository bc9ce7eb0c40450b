"""SE(2) poses as arrays and pose interpolation.

Poses are arrays ``[..., 3]`` of ``[x_m, y_m, yaw_rad]``, each the transform of a child frame
into its parent (``T_parent_child``), yaw counter-clockwise.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Compose poses, ``a * b``, broadcasting over leading axes.

    Parameters
    ----------
    a, b : ndarray, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def inverse(a: np.ndarray) -> np.ndarray:
    """Invert poses, shape (..., 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], -a[..., 2]], axis=-1)


def _v_coefficients(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sin(t)/t`` and ``(1 - cos(t))/t``, with their limits at t = 0."""
    small = np.abs(theta) < 1e-6
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, theta / 2.0, (1.0 - np.cos(safe)) / safe)
    return a, b


def se2_exp(twist: np.ndarray) -> np.ndarray:
    """Exponential map: twists ``[v_x, v_y, omega]`` (shape (..., 3)) to poses (..., 3)."""
    twist = np.asarray(twist, dtype=float)
    a, b = _v_coefficients(twist[..., 2])
    vx, vy = twist[..., 0], twist[..., 1]
    return np.stack([a * vx - b * vy, b * vx + a * vy, wrap_angle(twist[..., 2])], axis=-1)


def se2_log(pose: np.ndarray) -> np.ndarray:
    """Logarithm map, the inverse of :func:`se2_exp` for yaw in (-pi, pi)."""
    pose = np.asarray(pose, dtype=float)
    theta = wrap_angle(pose[..., 2])
    a, b = _v_coefficients(theta)
    det = a * a + b * b
    x, y = pose[..., 0], pose[..., 1]
    return np.stack([(a * x + b * y) / det, (-b * x + a * y) / det, theta], axis=-1)


def interpolate_poses(times_us: np.ndarray, key_times_us: np.ndarray, key_poses: np.ndarray) -> np.ndarray:
    """Interpolate poses at ``times_us`` along the geodesics between key poses.

    Between two keys the motion is taken as constant velocity in SE(2) (a circular arc);
    before the first and after the last key it is extrapolated with the nearest segment's
    velocity.

    Parameters
    ----------
    times_us : ndarray of int, shape (n,)
        Query times in microseconds.
    key_times_us : ndarray of int, shape (m,)
        Strictly increasing key times.
    key_poses : ndarray, shape (m, 3)
        Poses at the key times.

    Returns
    -------
    ndarray, shape (n, 3)
    """
    key_times_us = np.asarray(key_times_us, dtype=np.int64)
    key_poses = np.asarray(key_poses, dtype=float)
    times_us = np.asarray(times_us, dtype=np.int64)
    if key_times_us.size == 1:
        return np.broadcast_to(key_poses[0], (times_us.size, 3)).copy()
    if np.any(np.diff(key_times_us) <= 0):
        raise ValueError("key_times_us must be strictly increasing")
    segment = np.clip(np.searchsorted(key_times_us, times_us, side="right") - 1, 0, key_times_us.size - 2)
    t0, t1 = key_times_us[segment], key_times_us[segment + 1]
    fraction = (times_us - t0).astype(float) / (t1 - t0).astype(float)
    start = key_poses[segment]
    delta = se2_log(compose(inverse(start), key_poses[segment + 1]))
    return compose(start, se2_exp(fraction[:, None] * delta))
