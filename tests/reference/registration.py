"""A reference for ``radarmap_plugins.odometry.registration_kernels.gauss_newton``: the same
Gauss-Newton in whole-array numpy, associations by a scipy k-d tree.

The registration of a scan's oriented surface points against those of recent keyframes, by
Gauss-Newton on the scan's SE(2) pose over robust point-to-line distances.

For an association of the scan's surface point ``p`` (normal ``m``, weight ``a``) with a
keyframe surface point ``q`` (normal ``n``, weight ``b``), the residual is
``r = n^T (R p + t - q)``, weighted by ``sqrt(a b)`` and by Cauchy's ``1 / (1 + (r / c)^2)``
(iteratively reweighted least squares). A point is associated with the nearest keyframe point
within the association radius, and the pair kept if their normals are within 45 degrees
(either sign).
"""

from __future__ import annotations

import math

import numpy as np

from radarmap_plugins.odometry.registration import Registration
from radarmap_plugins.odometry.registration_kernels import LEVER_M, SIMILAR_NORMALS
from radarmap_plugins.odometry.surfaces import Surfaces

def _associate(source: Surfaces, target: Surfaces, tree, pose: np.ndarray, radius_m: float):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    moved = source.points @ np.array([[c, s], [-s, c]]) + pose[:2]
    distance, nearest = tree.query(moved, k=1, distance_upper_bound=radius_m)
    found = np.isfinite(distance)
    src, tgt = np.flatnonzero(found), nearest[found]
    normals = source.normals[src] @ np.array([[c, s], [-s, c]])
    similar = np.abs(np.sum(normals * target.normals[tgt], axis=1)) >= SIMILAR_NORMALS
    return src[similar], tgt[similar]


def _system(source: Surfaces, target: Surfaces, pose: np.ndarray, src: np.ndarray, tgt: np.ndarray,
            loss_scale_m: float, point_to_point: bool):
    """Residuals, Jacobian rows and IRLS weights of the associations at ``pose`` (two rows per
    association for point-to-point, x then y; one for point-to-line)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    p = source.points[src]
    moved = np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]]) + pose[:2]
    turn = np.column_stack([-s * p[:, 0] - c * p[:, 1], c * p[:, 0] - s * p[:, 1]])     # d(R p)/d(yaw)
    pair_weight = np.sqrt(source.weights[src] * target.weights[tgt])
    if point_to_point:
        delta = moved - target.points[tgt]
        distance = np.hypot(delta[:, 0], delta[:, 1])
        robust = 1.0 / (1.0 + (distance / loss_scale_m) ** 2)
        ones, zeros = np.ones(len(src)), np.zeros(len(src))
        jacobian = np.concatenate([np.column_stack([ones, zeros, turn[:, 0]]), np.column_stack([zeros, ones, turn[:, 1]])])
        weight = np.tile(pair_weight * robust, 2)
        return delta.T.ravel(), jacobian, weight, robust
    n = target.normals[tgt]
    residual = np.sum(n * (moved - target.points[tgt]), axis=1)
    jacobian = np.column_stack([n[:, 0], n[:, 1], np.sum(n * turn, axis=1)])
    robust = 1.0 / (1.0 + (residual / loss_scale_m) ** 2)
    return residual, jacobian, pair_weight * robust, robust


def register_reference(source: Surfaces, target: Surfaces, tree, initial: np.ndarray, radii_m: tuple[float, ...], *,
             loss_scale_m: float, iterations: int = 12, tolerance: float = 1e-5,
             point_to_point: bool = False) -> Registration:
    """Register ``source`` (a scan's surface points, sensor frame) to ``target`` (keyframes').

    Parameters
    ----------
    source, target : Surfaces
    tree : scipy.spatial.cKDTree
        Over ``target.points``.
    initial : ndarray, shape (3,)
        The first guess of the scan's pose in the target's frame.
    radii_m : tuple of float
        Association radii, one Gauss-Newton phase each (CFEAR: 2r, then r).
    loss_scale_m : float
        Cauchy's scale ``c``.
    point_to_point : bool
        Minimise the distances between the associated surface points themselves instead of
        their distances along the keyframe point's normal.
    iterations : int
        Per phase, at most.
    tolerance : float
        A phase ends when a step moves the pose by less (metres and radians).

    Returns
    -------
    Registration
    """
    pose = np.asarray(initial, dtype=float).copy()
    src = tgt = np.zeros(0, dtype=np.int64)
    for radius_m in radii_m:
        for _ in range(iterations):
            src, tgt = _associate(source, target, tree, pose, radius_m)
            if src.size < 3:
                break
            residual, jacobian, weight, _ = _system(source, target, pose, src, tgt, loss_scale_m, point_to_point)
            hessian = jacobian.T @ (weight[:, None] * jacobian)
            gradient = jacobian.T @ (weight * residual)
            try:
                step = -np.linalg.solve(hessian, gradient)
            except np.linalg.LinAlgError:
                break
            if not np.all(np.isfinite(step)):
                break
            pose += step
            if np.max(np.abs(step)) < tolerance:
                break
    src, tgt = _associate(source, target, tree, pose, radii_m[-1])
    if src.size < 3:
        return Registration(pose, int(src.size), 0.0, math.inf)
    _, jacobian, weight, robust = _system(source, target, pose, src, tgt, loss_scale_m, point_to_point)
    scaled = jacobian * np.array([1.0, 1.0, 1.0 / LEVER_M])
    eigenvalues = np.linalg.eigvalsh(scaled.T @ (weight[:, None] * scaled))
    condition = math.inf if eigenvalues[0] <= 0 else float(eigenvalues[-1] / eigenvalues[0])
    return Registration(pose, int(src.size), float(robust.sum()), condition)
