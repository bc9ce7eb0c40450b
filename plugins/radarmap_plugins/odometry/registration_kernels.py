"""The registration's Gauss-Newton in one compiled loop (see :mod:`.registration` for the cost).

Associations are found in square buckets of the keyframes' points, one side the largest radius
(or more, to bound their number), searched three by three around a scan point: the same nearest
point as comparing every pair (ties to the lower index), which a real Oxford scan's thousand
surface points against four keyframes' made the registration's largest cost. The numpy version
(a k-d tree, whole-array passes) is ``tests/reference/registration.py``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: Normals are similar when |m . n| is at least this (45 degrees).
SIMILAR_NORMALS = math.cos(math.radians(45.0))
#: The lever arm (metres) by which the rotation's column is scaled before the information
#: matrix's condition number is taken, so that it compares metres with metres.
LEVER_M = 10.0


#: Buckets per target point, at most (beyond, the buckets are made larger).
BUCKETS_PER_POINT = 4
#: A bucket's side is the radius times this, so that rounding in the bucket index cannot hide a
#: point nearer than the radius from the three by three searched.
BUCKET_MARGIN = 1.0 + 1e-9


@numba.njit(cache=True, nogil=True)
def _buckets(tp, side_m):
    """The finite target points in square buckets of at least ``side_m``: ``(x0, y0, side, nx,
    ny, start, order)``; bucket ``b = ix * ny + iy`` holds ``order[start[b]:start[b + 1]]``, in
    increasing index."""
    m = tp.shape[0]
    x0, y0, x1, y1 = math.inf, math.inf, -math.inf, -math.inf
    finite = 0
    for j in range(m):
        x, y = tp[j, 0], tp[j, 1]
        if math.isfinite(x) and math.isfinite(y):
            x0, y0, x1, y1 = min(x0, x), min(y0, y), max(x1, x), max(y1, y)
            finite += 1
    if finite == 0:
        return 0.0, 0.0, side_m, 1, 1, np.zeros(2, dtype=np.int64), np.zeros(0, dtype=np.int64)
    side = side_m
    limit = BUCKETS_PER_POINT * finite + 16
    if not (math.isfinite(x1 - x0) and math.isfinite(y1 - y0)):
        side, nx, ny = math.inf, 1, 1            # spans beyond floats: one bucket, searched whole
    else:
        while ((x1 - x0) / side + 1.0) * ((y1 - y0) / side + 1.0) > limit:
            side *= 2.0
        nx, ny = int((x1 - x0) / side) + 1, int((y1 - y0) / side) + 1
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    bucket = np.full(m, -1, dtype=np.int64)
    for j in range(m):
        x, y = tp[j, 0], tp[j, 1]
        if math.isfinite(x) and math.isfinite(y):
            ix = min(int((x - x0) / side), nx - 1) if nx > 1 else 0
            iy = min(int((y - y0) / side), ny - 1) if ny > 1 else 0
            bucket[j] = ix * ny + iy
            start[bucket[j] + 1] += 1
    for b in range(nx * ny):
        start[b + 1] += start[b]
    filled = start[:-1].copy()
    order = np.empty(finite, dtype=np.int64)
    for j in range(m):
        if bucket[j] >= 0:
            order[filled[bucket[j]]] = j
            filled[bucket[j]] += 1
    return x0, y0, side, nx, ny, start, order


@numba.njit(cache=True, nogil=True, inline="always")
def _nearest(mx, my, tp, bound, grid):
    """The index of the target point nearest to ``(mx, my)`` at a squared distance below
    ``bound`` (ties to the lower index), or -1."""
    x0, y0, side, nx, ny, start, order = grid
    best, nearest = bound, -1
    if not (math.isfinite(mx) and math.isfinite(my)):
        return -1
    if nx == 1 and ny == 1:
        ix = iy = 0
    else:
        fx, fy = math.floor((mx - x0) / side), math.floor((my - y0) / side)
        if not (-1.0 <= fx <= nx and -1.0 <= fy <= ny):
            return -1
        ix, iy = int(fx), int(fy)
    for bx in range(max(ix - 1, 0), min(ix + 1, nx - 1) + 1):
        for by in range(max(iy - 1, 0), min(iy + 1, ny - 1) + 1):
            b = bx * ny + by
            for k in range(start[b], start[b + 1]):
                j = order[k]
                dx, dy = mx - tp[j, 0], my - tp[j, 1]
                d2 = dx * dx + dy * dy
                if d2 < best or (d2 == best and j < nearest):
                    best, nearest = d2, j
    return nearest


@numba.njit(cache=True, nogil=True)
def _associate(sp, sn, tp, tn, pose, radius_m, src, tgt, grid):
    """Fill ``src``/``tgt`` with the associations at ``pose``; return their number. ``grid``
    (:func:`_buckets`) has buckets of at least ``radius_m``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    bound = radius_m * radius_m
    count = 0
    for i in range(sp.shape[0]):
        mx = c * sp[i, 0] - s * sp[i, 1] + pose[0]
        my = s * sp[i, 0] + c * sp[i, 1] + pose[1]
        nearest = _nearest(mx, my, tp, bound, grid)
        if nearest < 0:
            continue
        nx, ny = c * sn[i, 0] - s * sn[i, 1], s * sn[i, 0] + c * sn[i, 1]
        if abs(nx * tn[nearest, 0] + ny * tn[nearest, 1]) >= SIMILAR_NORMALS:
            src[count], tgt[count] = i, nearest
            count += 1
    return count


@numba.njit(cache=True, nogil=True, inline="always")
def _accumulate(h, g, w, r0, r1, r2, residual):
    """Add one weighted row ``(r0, r1, r2)`` and its residual to ``h`` and ``g``."""
    g[0] += w * r0 * residual
    g[1] += w * r1 * residual
    g[2] += w * r2 * residual
    h[0, 0] += w * r0 * r0
    h[0, 1] += w * r0 * r1
    h[0, 2] += w * r0 * r2
    h[1, 1] += w * r1 * r1
    h[1, 2] += w * r1 * r2
    h[2, 2] += w * r2 * r2


@numba.njit(cache=True, nogil=True)
def _normal_equations(sp, sw, tp, tn, tw, pose, src, tgt, count, loss_scale_m, point_to_point, lever_m):
    """``H = J^T W J`` and ``g = J^T W r`` of the associations (the rotation's column divided by
    ``lever_m``), and the summed robust weights."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    h = np.zeros((3, 3))
    g = np.zeros(3)
    support = 0.0
    for k in range(count):
        i, j = src[k], tgt[k]
        px, py = sp[i, 0], sp[i, 1]
        mx, my = c * px - s * py + pose[0], s * px + c * py + pose[1]
        tx, ty = -s * px - c * py, c * px - s * py          # d(R p)/d(yaw)
        pair = math.sqrt(sw[i] * tw[j])
        if point_to_point:
            dx, dy = mx - tp[j, 0], my - tp[j, 1]
            robust = 1.0 / (1.0 + (dx * dx + dy * dy) / (loss_scale_m * loss_scale_m))
            w = pair * robust
            _accumulate(h, g, w, 1.0, 0.0, tx / lever_m, dx)
            _accumulate(h, g, w, 0.0, 1.0, ty / lever_m, dy)
        else:
            nx, ny = tn[j, 0], tn[j, 1]
            residual = nx * (mx - tp[j, 0]) + ny * (my - tp[j, 1])
            robust = 1.0 / (1.0 + (residual / loss_scale_m) ** 2)
            _accumulate(h, g, pair * robust, nx, ny, (nx * tx + ny * ty) / lever_m, residual)
        support += robust
    h[1, 0], h[2, 0], h[2, 1] = h[0, 1], h[0, 2], h[1, 2]
    return h, g, support


@numba.njit(cache=True, nogil=True, inline="always")
def _det3(a00, a01, a02, a10, a11, a12, a20, a21, a22):
    return a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20) + a02 * (a10 * a21 - a11 * a20)


@numba.njit(cache=True, nogil=True)
def _solve3(h, g):
    """``h x = g`` for a 3 x 3 ``h`` by Cramer's rule, as three floats; NaNs where it is singular."""
    det = _det3(h[0, 0], h[0, 1], h[0, 2], h[1, 0], h[1, 1], h[1, 2], h[2, 0], h[2, 1], h[2, 2])
    if not abs(det) > 1e-300:
        return math.nan, math.nan, math.nan
    x0 = _det3(g[0], h[0, 1], h[0, 2], g[1], h[1, 1], h[1, 2], g[2], h[2, 1], h[2, 2]) / det
    x1 = _det3(h[0, 0], g[0], h[0, 2], h[1, 0], g[1], h[1, 2], h[2, 0], g[2], h[2, 2]) / det
    x2 = _det3(h[0, 0], h[0, 1], g[0], h[1, 0], h[1, 1], g[1], h[2, 0], h[2, 1], g[2]) / det
    return x0, x1, x2


@numba.njit(cache=True, nogil=True)
def _symmetric_eigenvalues(h):
    """The eigenvalues of a symmetric 3 x 3 matrix, ascending (the trigonometric closed form)."""
    p1 = h[0, 1] ** 2 + h[0, 2] ** 2 + h[1, 2] ** 2
    q = (h[0, 0] + h[1, 1] + h[2, 2]) / 3.0
    if p1 <= 0.0:
        a, b, c = h[0, 0], h[1, 1], h[2, 2]
        low, high = min(a, b, c), max(a, b, c)
        return low, a + b + c - low - high, high
    p2 = (h[0, 0] - q) ** 2 + (h[1, 1] - q) ** 2 + (h[2, 2] - q) ** 2 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    b00, b11, b22 = (h[0, 0] - q) / p, (h[1, 1] - q) / p, (h[2, 2] - q) / p
    b01, b02, b12 = h[0, 1] / p, h[0, 2] / p, h[1, 2] / p
    r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02))
    phi = math.acos(min(max(r, -1.0), 1.0)) / 3.0
    largest = q + 2.0 * p * math.cos(phi)
    smallest = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return smallest, 3.0 * q - largest - smallest, largest


@numba.njit(cache=True, nogil=True)
def gauss_newton(sp, sn, sw, tp, tn, tw, initial, radii_m, loss_scale_m, iterations, tolerance, point_to_point):
    """Register surface points ``(sp, sn, sw)`` to ``(tp, tn, tw)`` from ``initial``.

    Parameters
    ----------
    sp, sn : ndarray, shape (n, 2)
        The scan's surface points and normals, sensor frame.
    sw : ndarray, shape (n,)
    tp, tn : ndarray, shape (m, 2)
        The keyframes' surface points and normals.
    tw : ndarray, shape (m,)
    initial : ndarray, shape (3,)
    radii_m : ndarray, shape (phases,)
        One Gauss-Newton phase per association radius.
    loss_scale_m : float
    iterations : int
        Per phase, at most.
    tolerance : float
        A phase ends when a step moves the pose by less.
    point_to_point : bool

    Returns
    -------
    pose : ndarray, shape (3,)
    associations : int
    support : float
        The summed robust weights of the final associations.
    condition : float
        Of the final information matrix, the rotation scaled by :data:`LEVER_M`; inf if singular
        or fewer than 3 associations.
    """
    pose = initial.copy()
    src = np.empty(sp.shape[0], dtype=np.int64)
    tgt = np.empty(sp.shape[0], dtype=np.int64)
    grid = _buckets(tp, radii_m.max() * BUCKET_MARGIN)
    for radius_m in radii_m:
        for _ in range(iterations):
            count = _associate(sp, sn, tp, tn, pose, radius_m, src, tgt, grid)
            if count < 3:
                break
            h, g, _ = _normal_equations(sp, sw, tp, tn, tw, pose, src, tgt, count, loss_scale_m, point_to_point, 1.0)
            s0, s1, s2 = _solve3(h, g)
            if not (math.isfinite(s0) and math.isfinite(s1) and math.isfinite(s2)):
                break
            pose[0] -= s0
            pose[1] -= s1
            pose[2] -= s2
            if max(abs(s0), abs(s1), abs(s2)) < tolerance:
                break
    count = _associate(sp, sn, tp, tn, pose, radii_m[radii_m.size - 1], src, tgt, grid)
    if count < 3:
        return pose, count, 0.0, np.inf
    h, _, support = _normal_equations(sp, sw, tp, tn, tw, pose, src, tgt, count, loss_scale_m, point_to_point, LEVER_M)
    smallest, _, largest = _symmetric_eigenvalues(h)
    condition = np.inf if smallest <= 0.0 else largest / smallest
    return pose, count, support, condition
