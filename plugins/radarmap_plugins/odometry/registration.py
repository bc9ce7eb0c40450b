"""CFEAR's registration (method.md 10, step 4): a scan's oriented surface points against those of
recent keyframes, by Gauss-Newton on the scan's SE(2) pose over robust point-to-line distances.

For an association of the scan's surface point ``p`` (normal ``m``, weight ``a``) with a
keyframe surface point ``q`` (normal ``n``, weight ``b``), the residual is
``r = n^T (R p + t - q)``, weighted by ``sqrt(a b)`` and by Cauchy's ``1 / (1 + (r / c)^2)``
(iteratively reweighted least squares). A point is associated with the nearest keyframe point
within the association radius if their normals are within 45 degrees (either sign). The loop is
compiled (:mod:`.registration_kernels`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .registration_kernels import gauss_newton
from .surfaces import Surfaces


@dataclass(frozen=True)
class Registration:
    """The outcome of :func:`register`.

    Attributes
    ----------
    pose : ndarray, shape (3,)
        The scan's pose ``[x_m, y_m, yaw_rad]`` in the keyframes' frame.
    associations : int
        Associated surface points at the end.
    support : float
        Their summed robust weights: how much of the scan agrees with the keyframes.
    condition : float
        The condition number of the information matrix (rotation scaled by
        :data:`.registration_kernels.LEVER_M`); infinite where it is singular.
    """

    pose: np.ndarray
    associations: int
    support: float
    condition: float


def register(source: Surfaces, target: Surfaces, initial: np.ndarray, radii_m: tuple[float, ...], *,
             loss_scale_m: float, iterations: int = 12, tolerance: float = 1e-5,
             point_to_point: bool = False) -> Registration:
    """Register ``source`` (a scan's surface points, sensor frame) to ``target`` (keyframes').

    Parameters
    ----------
    source, target : Surfaces
    initial : ndarray, shape (3,)
        The first guess of the scan's pose in the target's frame.
    radii_m : tuple of float
        Association radii, one Gauss-Newton phase each (CFEAR: 2r, then r).
    loss_scale_m : float
        Cauchy's scale ``c``.
    iterations : int
        Per phase, at most.
    tolerance : float
        A phase ends when a step moves the pose by less (metres and radians).
    point_to_point : bool
        Minimise the distances between the associated surface points themselves instead of
        their distances along the keyframe point's normal.

    Returns
    -------
    Registration
    """
    if len(source) < 3 or len(target) < 3:
        return Registration(np.asarray(initial, dtype=float).copy(), 0, 0.0, math.inf)
    pose, count, support, condition = gauss_newton(
        source.points, source.normals, source.weights, target.points, target.normals, target.weights,
        np.asarray(initial, dtype=float), np.asarray(radii_m, dtype=float), float(loss_scale_m), int(iterations),
        float(tolerance), bool(point_to_point))
    return Registration(pose, int(count), float(support), float(condition))
