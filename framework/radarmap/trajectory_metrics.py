"""How far an estimated planar trajectory is from a reference: the measures of the odometry
literature, computed as ``evo`` computes them (tests/test_trajectory.py compares the two).

- **Relative pose error per frame** (RPE): for consecutive matched poses ``i, i + 1``,
  ``E = (Q_i^-1 Q_{i+1})^-1 (P_i^-1 P_{i+1})`` with ``Q`` the reference and ``P`` the estimate;
  its translation's norm (m) and its rotation's angle (deg).
- **Absolute trajectory error** (ATE): the estimate's positions aligned to the reference's by the
  least-squares rigid motion of the plane (Umeyama 1991 in 2-D, no scale), then the distances.
- **Drift** (KITTI style): for each path length ``L`` and each start pose ``i``, the pose ``j``
  after it whose reference path length from ``i`` is nearest ``L`` (within 10 % of ``L``, else no
  pair): ``E`` as above for the pair ``(i, j)``, its translation as % of ``L`` and its rotation in
  deg per 100 m. Every pair of every length counts once in the overall mean. This is evo's RPE
  with ``delta_unit: meters, all_pairs, pairs_from_reference`` divided by ``L``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import DataError
from .se2 import compose, inverse, wrap_angle
from .trajectory import Trajectory, associate

#: Sub-sequence lengths of the drift, metres (the KITTI benchmark uses 100-800 m, for
#: kilometres of drive; these suit the loops of hundreds of metres a radar log often is).
DEFAULT_LENGTHS_M = (10.0, 20.0, 50.0, 100.0, 200.0)
#: A drift pair's reference path length may differ from L by this fraction of L.
LENGTH_TOLERANCE = 0.1


def relative_errors(estimate: np.ndarray, reference: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation (m) and rotation (deg) of the relative error of each pair of poses.

    Parameters
    ----------
    estimate, reference : ndarray, shape (n, 3)
        Matched poses ``[x_m, y_m, yaw_rad]``.
    pairs : ndarray of int, shape (m, 2)
        Index pairs ``(i, j)``.

    Returns
    -------
    translation_m, rotation_deg : ndarray, shape (m,)
    """
    i, j = pairs[:, 0], pairs[:, 1]
    q_rel = compose(inverse(reference[i]), reference[j])
    p_rel = compose(inverse(estimate[i]), estimate[j])
    error = compose(inverse(q_rel), p_rel)
    return np.hypot(error[:, 0], error[:, 1]), np.degrees(np.abs(wrap_angle(error[:, 2])))


def align(estimate_xy: np.ndarray, reference_xy: np.ndarray) -> np.ndarray:
    """The rigid motion of the plane that best maps estimated positions onto the reference's.

    Parameters
    ----------
    estimate_xy, reference_xy : ndarray, shape (n, 2)
        Matched positions, n >= 2, not all equal.

    Returns
    -------
    ndarray, shape (3,)
        ``[x_m, y_m, yaw_rad]`` minimising the summed squared distances (no scale).
    """
    mean_e, mean_r = estimate_xy.mean(axis=0), reference_xy.mean(axis=0)
    e, r = estimate_xy - mean_e, reference_xy - mean_r
    yaw = math.atan2(float(np.sum(e[:, 0] * r[:, 1] - e[:, 1] * r[:, 0])), float(np.sum(e[:, 0] * r[:, 0] + e[:, 1] * r[:, 1])))
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([mean_r[0] - (c * mean_e[0] - s * mean_e[1]), mean_r[1] - (s * mean_e[0] + c * mean_e[1]), yaw])


def drift_pairs(reference_xy: np.ndarray, length_m: float) -> np.ndarray:
    """Pairs ``(i, j)``, ``j > i``, whose reference path length is nearest ``length_m`` (within
    :data:`LENGTH_TOLERANCE` of it).

    Parameters
    ----------
    reference_xy : ndarray, shape (n, 2)
    length_m : float

    Returns
    -------
    ndarray of int, shape (m, 2)
    """
    path = np.r_[0.0, np.cumsum(np.hypot(*np.diff(reference_xy, axis=0).T))]
    n = path.size
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    starts = np.arange(n - 1)
    # the nearest of the two path points around path[i] + L, after i
    target = path[starts] + length_m
    after = np.clip(np.searchsorted(path, target, side="left"), starts + 1, n - 1)
    before = np.maximum(after - 1, starts + 1)
    # ties go to the earliest pose (a vehicle standing still repeats a path length), as an
    # argmin over the path from i + 1 does
    before = np.maximum(np.searchsorted(path, path[before], side="left"), starts + 1)
    j = np.where(np.abs(path[before] - target) <= np.abs(path[after] - target), before, after)
    ok = np.abs(path[j] - target) <= length_m * LENGTH_TOLERANCE
    return np.column_stack([starts[ok], j[ok]]).astype(np.int64)


def _summary(values: np.ndarray) -> dict[str, float] | None:
    if values.size == 0:
        return None
    return {"mean": float(values.mean()), "rmse": float(np.sqrt(np.mean(values**2))),
            "median": float(np.median(values)), "max": float(values.max())}


def length_key(length_m: float) -> str:
    """A sub-sequence length as ``drift.per_length`` names it: ``50`` for 50 m, and as many
    digits as it takes to tell two lengths apart (``50.0000001``)."""
    short = f"{length_m:g}"
    return short if float(short) == length_m else repr(float(length_m))


def evaluate_trajectory(estimate: Trajectory, reference: Trajectory, *, lengths_m: tuple[float, ...] = DEFAULT_LENGTHS_M,
                        max_difference_s: float = 0.01) -> dict[str, Any]:
    """RPE per frame, ATE after alignment and drift of ``estimate`` against ``reference``.

    Parameters
    ----------
    estimate, reference : Trajectory
    lengths_m : tuple of float
        The drift's sub-sequence lengths.
    max_difference_s : float
        The largest time difference of a matched pair of poses.

    Returns
    -------
    dict
        ``matched_poses``, ``reference_path_m``; ``rpe_per_frame`` and ``ate`` with ``mean``,
        ``rmse``, ``median``, ``max`` (``translation_m``, ``rotation_deg``; ATE in metres) and
        the ATE's ``alignment`` ``[x_m, y_m, yaw_rad]``; ``drift`` with each length's ``pairs``,
        ``translation_pct`` and ``rotation_deg_per_100m`` and their means over every pair
        (None where a length has no pair: the reference path is shorter).

    Raises
    ------
    DataError
        Either trajectory has fewer than two poses, or fewer than two match in time.
    """
    for name, trajectory in (("estimate", estimate), ("reference", reference)):
        if len(trajectory) < 2:
            raise DataError(f"the {name} has {len(trajectory)} pose{'' if len(trajectory) == 1 else 's'}; "
                            "at least two are needed")
    est_index, ref_index = associate(estimate, reference, max_difference_s)
    if est_index.size < 2:
        raise DataError(f"only {est_index.size} poses of the estimate (of {len(estimate)}) lie within "
                        f"{max_difference_s} s of a reference pose (of {len(reference)}); are both on the same clock?")
    est, ref = estimate.poses[est_index], reference.poses[ref_index]
    consecutive = np.column_stack([np.arange(est.shape[0] - 1), np.arange(1, est.shape[0])])
    rpe_t, rpe_r = relative_errors(est, ref, consecutive)

    alignment = align(est[:, :2], ref[:, :2])
    aligned = compose(alignment, est)
    ate = np.hypot(*(aligned[:, :2] - ref[:, :2]).T)

    lengths_m = tuple(dict.fromkeys(float(v) for v in lengths_m))       # each length once, in order
    per_length, all_t, all_r = {}, [], []
    for length_m in lengths_m:
        pairs = drift_pairs(ref[:, :2], length_m)
        t, r = relative_errors(est, ref, pairs)
        t_pct, r_100 = 100.0 * t / length_m, 100.0 * r / length_m
        all_t.append(t_pct)
        all_r.append(r_100)
        per_length[length_key(length_m)] = {
            "pairs": int(pairs.shape[0]),
            "translation_pct": float(t_pct.mean()) if t_pct.size else None,
            "rotation_deg_per_100m": float(r_100.mean()) if r_100.size else None,
        }
    all_t, all_r = np.concatenate(all_t), np.concatenate(all_r)
    return {
        "matched_poses": int(est.shape[0]),
        "reference_path_m": float(np.sum(np.hypot(*np.diff(ref[:, :2], axis=0).T))),
        "rpe_per_frame": {"translation_m": _summary(rpe_t), "rotation_deg": _summary(rpe_r)},
        "ate": {"translation_m": _summary(ate), "alignment": [float(v) for v in alignment]},
        "drift": {
            "lengths_m": [float(v) for v in lengths_m],
            "length_tolerance": LENGTH_TOLERANCE,
            "translation_pct": float(all_t.mean()) if all_t.size else None,
            "rotation_deg_per_100m": float(all_r.mean()) if all_r.size else None,
            "per_length": per_length,
        },
    }
