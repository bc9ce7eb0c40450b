"""A reference for ``radarmap_plugins.odometry.surfaces.surface_points``: the same neighbourhoods
by a scipy k-d tree and whole-array numpy (the normals from them by the plugin's own
``oriented``: what is checked here is the gathering of the neighbourhoods)."""

from __future__ import annotations

import numpy as np

from radarmap_plugins.odometry.surfaces import Surfaces, oriented


def surface_points_reference(points: np.ndarray, weights: np.ndarray, grid_m: float, min_points: int = 6,
                             max_condition: float = 1e4) -> Surfaces:
    """Oriented surface points of a scan's returns (CFEAR's step 3).

    The points are gridded at ``grid_m``; for every occupied cell, the points within ``grid_m``
    of the cell's centroid (at least ``min_points``) give a weighted mean and covariance, and the
    normal is the covariance's eigenvector of the smaller eigenvalue. Neighbourhoods whose
    covariance has a condition number above ``max_condition`` are dropped.

    Parameters
    ----------
    points : ndarray, shape (n, 2)
    weights : ndarray, shape (n,)
        Positive.
    grid_m : float
    min_points : int
    max_condition : float

    Returns
    -------
    Surfaces
    """
    from scipy.spatial import cKDTree

    if len(points) < min_points:
        return Surfaces.concatenate([])
    cell = np.floor(points / grid_m).astype(np.int64)
    key = (cell[:, 0] - cell[:, 0].min()) * (int(cell[:, 1].max() - cell[:, 1].min()) + 1) + (cell[:, 1] - cell[:, 1].min())
    _, owner = np.unique(key, return_inverse=True)
    count = np.bincount(owner)
    centroids = np.column_stack([np.bincount(owner, points[:, 0]), np.bincount(owner, points[:, 1])]) / count[:, None]
    pairs = cKDTree(centroids).sparse_distance_matrix(cKDTree(points), grid_m, output_type="ndarray")
    centre, member = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    m = len(centroids)
    n_near = np.bincount(centre, minlength=m)
    w = weights[member]
    total = np.bincount(centre, w, minlength=m)
    x, y = points[member, 0], points[member, 1]
    mean_x = np.bincount(centre, w * x, minlength=m) / np.maximum(total, 1e-300)
    mean_y = np.bincount(centre, w * y, minlength=m) / np.maximum(total, 1e-300)
    dx, dy = x - mean_x[centre], y - mean_y[centre]
    sxx = np.bincount(centre, w * dx * dx, minlength=m) / np.maximum(total, 1e-300)
    sxy = np.bincount(centre, w * dx * dy, minlength=m) / np.maximum(total, 1e-300)
    syy = np.bincount(centre, w * dy * dy, minlength=m) / np.maximum(total, 1e-300)
    return oriented(n_near, total, mean_x, mean_y, sxx, sxy, syy, min_points, max_condition)
