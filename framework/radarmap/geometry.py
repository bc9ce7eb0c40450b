"""SE(2) poses as arrays, pose interpolation, and the projection of polar bins onto the grid.

Poses are arrays ``[..., 3]`` of ``[x_m, y_m, yaw_rad]``, each the transform of a child frame
into its parent (``T_parent_child``), yaw counter-clockwise.
"""

from __future__ import annotations

import numpy as np

from .types import CellMeasurements, Detections, GridSpec, Likelihoods, Scan

_SMALL_ANGLE = 1e-9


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


class AzimuthLookup:
    """Nearest-azimuth search for one scan's beam angles.

    Also tells whether a bearing lies within half the gap from its nearest azimuth to that
    azimuth's nearer neighbour, so that a sector scan does not claim cells outside its sector.
    Uniformly spaced azimuths (the usual case) are found by arithmetic, others by bisection.

    Parameters
    ----------
    azimuths_rad : ndarray, shape (n_azimuths,)
        Needs at least two azimuths.
    """

    def __init__(self, azimuths_rad: np.ndarray) -> None:
        wrapped = np.mod(azimuths_rad, 2.0 * np.pi)
        self.order = np.argsort(wrapped, kind="stable")
        self.sorted = wrapped[self.order]
        gaps = np.diff(np.concatenate([self.sorted, self.sorted[:1] + 2.0 * np.pi]))
        self.half_width = 0.5 * np.minimum(gaps, np.roll(gaps, 1)) * (1.0 + 1e-9)
        n = self.sorted.size
        self.step = 2.0 * np.pi / n
        uniform = np.allclose(gaps, self.step, rtol=1e-6, atol=1e-9)
        self.uniform = bool(uniform)

    def __call__(self, bearing_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices (into the scan's rows) of the nearest azimuths, and the within-sector mask."""
        n = self.sorted.size
        b = np.mod(bearing_rad, 2.0 * np.pi)
        if self.uniform:
            nearest = np.rint((b - self.sorted[0]) / self.step).astype(np.intp) % n
            return self.order[nearest], np.ones(b.shape, dtype=bool)
        upper = np.searchsorted(self.sorted, b) % n
        lower = (upper - 1) % n
        d_upper = np.abs(wrap_angle(b - self.sorted[upper]))
        d_lower = np.abs(wrap_angle(b - self.sorted[lower]))
        nearest = np.where(d_upper < d_lower, upper, lower)
        within = np.minimum(d_upper, d_lower) <= self.half_width[nearest]
        return self.order[nearest], within


def _gather(values: np.ndarray, use: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The values of the bins in ``use``; a value common to all bins stays a scalar."""
    values = np.asarray(values, dtype=float)
    if values.size == 1:
        return values.reshape(())
    return np.broadcast_to(values, shape)[use]


def _cell_sum(values: np.ndarray, flat: np.ndarray, n_bins: np.ndarray, cells: np.ndarray,
              n_cells: int) -> np.ndarray:
    """Sum of ``values`` over each observed cell's bins (``n_bins * value`` for a scalar)."""
    if np.ndim(values) == 0:
        return n_bins * values
    return np.bincount(flat, weights=values, minlength=n_cells)[cells]


def _pick(values: np.ndarray, index: np.ndarray | None) -> np.ndarray:
    return values if np.ndim(values) == 0 else values[index]


def project_to_grid(
    scan: Scan, detections: Detections, likelihoods: Likelihoods, grid: GridSpec
) -> CellMeasurements:
    """Aggregate one scan's polar measurements into at most one measurement per grid cell.

    Bins whose centre falls into a cell are aggregated (method.md section 6): the cell's
    decision is a detection if any of its ``n`` bins detected, its false-alarm likelihood is
    ``1 - prod(1 - theta_fa)`` over the bins, and its detection likelihood is that of the
    strongest bin (highest ``theta_d``) with the other bins' false alarms,
    ``1 - (1 - theta_d*) prod_{b != *}(1 - theta_fa_b)``. Cells inside the scan's footprint that
    contain no bin centre (cells finer than bins, at long range) take their nearest bin.
    Standard deviations are propagated to first order; ``theta_fa`` uncertainty is taken as
    common to the bins of a scan.

    Parameters
    ----------
    scan : Scan
        Supplies the geometry: azimuths, ranges and the pose of every azimuth.
    detections : Detections
        The decisions ``mask``, shape (n_azimuths, n_bins).
    likelihoods : Likelihoods
        Per-bin likelihoods; bins not ``informative`` are left out.
    grid : GridSpec
        The map grid.

    Returns
    -------
    CellMeasurements
    """
    shape = scan.power.shape
    n_y, n_x = grid.shape
    inv_res = 1.0 / grid.resolution_m
    poses = scan.poses_per_azimuth()
    heading = poses[:, 2] + scan.azimuths_rad
    ranges = scan.ranges_m.astype(np.float32)

    # continuous cell coordinates of every bin centre, shape (n_azimuths, n_bins); float32
    # keeps a thousandth of a cell at any grid size radarmap accepts
    gx = np.multiply.outer((np.cos(heading) * inv_res).astype(np.float32), ranges)
    gx += ((poses[:, 0] - grid.origin_m[0]) * inv_res).astype(np.float32)[:, None]
    gy = np.multiply.outer((np.sin(heading) * inv_res).astype(np.float32), ranges)
    gy += ((poses[:, 1] - grid.origin_m[1]) * inv_res).astype(np.float32)[:, None]
    use = (gx >= 0) & (gx < n_x) & (gy >= 0) & (gy < n_y)
    informative = np.broadcast_to(likelihoods.informative, shape)
    n_informative = int(np.count_nonzero(informative))
    if n_informative < informative.size:
        use &= informative
    n_outside = n_informative - int(np.count_nonzero(use))

    # truncation is floor here: every coordinate kept is non-negative
    flat = gy[use].astype(np.intp) * n_x + gx[use].astype(np.intp)
    detected = detections.mask[use]
    theta_d = _gather(likelihoods.theta_d, use, shape)
    theta_d_std = _gather(likelihoods.theta_d_std, use, shape)
    theta_fa = np.minimum(_gather(likelihoods.theta_fa, use, shape), 1.0 - 1e-12)
    theta_fa_std = _gather(likelihoods.theta_fa_std, use, shape)

    n_cells = grid.n_cells
    counts = np.bincount(flat, minlength=n_cells)
    cells = np.flatnonzero(counts)
    n_bins = counts[cells]
    any_detected = np.bincount(flat, weights=detected, minlength=n_cells)[cells] > 0
    log_keep = np.log1p(-theta_fa)
    log_q = _cell_sum(log_keep, flat, n_bins, cells, n_cells)
    fa_sensitivity = _cell_sum(theta_fa_std / (1.0 - theta_fa), flat, n_bins, cells, n_cells)

    # the strongest bin of each cell: highest theta_d (ties share the value, any one will do)
    rep = None
    if any(np.ndim(v) for v in (theta_d, theta_d_std, log_keep)):
        if np.ndim(theta_d):
            best = np.full(n_cells, -1.0)
            np.maximum.at(best, flat, theta_d)
            chosen = np.flatnonzero(theta_d == best[flat])
        else:
            chosen = np.arange(flat.size)
        representative = np.empty(n_cells, dtype=np.intp)
        representative[flat[chosen]] = chosen
        rep = representative[cells]
    others_keep = np.exp(log_q - _pick(log_keep, rep))

    agg = CellMeasurements(
        cells=cells,
        detected=any_detected,
        theta_d=1.0 - (1.0 - _pick(theta_d, rep)) * others_keep,
        theta_d_std=_pick(theta_d_std, rep) * others_keep,
        theta_fa=-np.expm1(log_q),
        theta_fa_std=np.exp(log_q) * fa_sensitivity,
        n_bins=n_bins,
        n_bins_inside=flat.size,
        n_bins_outside=n_outside,
    )
    fill = _nearest_bin_cells(scan, poses, counts, informative, grid)
    if fill is None:
        return agg
    fill_cells, a, k = fill
    pick = np.ravel_multi_index((a, k), shape)

    def at(values: np.ndarray) -> np.ndarray:
        return np.broadcast_to(values, shape).ravel()[pick]

    return CellMeasurements(
        cells=np.concatenate([agg.cells, fill_cells]),
        detected=np.concatenate([agg.detected, detections.mask.ravel()[pick]]),
        theta_d=np.concatenate([agg.theta_d, at(likelihoods.theta_d)]),
        theta_d_std=np.concatenate([agg.theta_d_std, at(likelihoods.theta_d_std)]),
        theta_fa=np.concatenate([agg.theta_fa, at(likelihoods.theta_fa)]),
        theta_fa_std=np.concatenate([agg.theta_fa_std, at(likelihoods.theta_fa_std)]),
        n_bins=np.concatenate([agg.n_bins, np.ones(fill_cells.size, dtype=agg.n_bins.dtype)]),
        n_bins_inside=flat.size,
        n_bins_outside=n_outside,
    )


def _nearest_bin_cells(
    scan: Scan, poses: np.ndarray, counts: np.ndarray, informative: np.ndarray, grid: GridSpec
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Cells in the scan's footprint holding no bin centre, with their nearest (azimuth, bin)."""
    if scan.n_azimuths < 2:
        return None
    n_y, n_x = grid.shape
    res = grid.resolution_m
    max_range = scan.n_bins * scan.resolution_m
    lo = (poses[:, :2].min(axis=0) - max_range - np.asarray(grid.origin_m)) / res
    hi = (poses[:, :2].max(axis=0) + max_range - np.asarray(grid.origin_m)) / res
    ix0, iy0 = np.maximum(np.floor(lo).astype(int), 0)
    ix1, iy1 = np.minimum(np.ceil(hi).astype(int), [n_x, n_y])
    if ix0 >= ix1 or iy0 >= iy1:
        return None
    ey, ex = np.nonzero(counts.reshape(n_y, n_x)[iy0:iy1, ix0:ix1] == 0)
    cx = grid.origin_m[0] + (ex + ix0 + 0.5) * res
    cy = grid.origin_m[1] + (ey + iy0 + 0.5) * res
    spread = float(np.max(np.hypot(poses[:, 0] - scan.pose.x_m, poses[:, 1] - scan.pose.y_m)))
    near = np.hypot(cx - scan.pose.x_m, cy - scan.pose.y_m) < max_range + spread
    ey, ex, cx, cy = ey[near], ex[near], cx[near], cy[near]
    if ey.size == 0:
        return None
    lookup = AzimuthLookup(scan.azimuths_rad)
    # bearing from the scan pose, then once more from the pose of the azimuth found
    az = lookup(np.arctan2(cy - scan.pose.y_m, cx - scan.pose.x_m) - scan.pose.yaw_rad)[0]
    az, within = lookup(np.arctan2(cy - poses[az, 1], cx - poses[az, 0]) - poses[az, 2])
    k = np.floor(np.hypot(cx - poses[az, 0], cy - poses[az, 1]) / scan.resolution_m).astype(np.intp)
    ok = within & (k < scan.n_bins)
    ok[ok] = informative[az[ok], k[ok]]
    cells = ((ey[ok] + iy0) * n_x + (ex[ok] + ix0)).astype(np.intp)
    return cells, az[ok], k[ok]


def bin_positions(scan: Scan, mask: np.ndarray) -> np.ndarray:
    """Map-frame positions of the centres of the bins selected by ``mask``.

    Parameters
    ----------
    scan : Scan
    mask : ndarray of bool, shape (n_azimuths, n_bins)

    Returns
    -------
    ndarray, shape (n, 2)
    """
    a, k = np.nonzero(mask)
    poses = scan.poses_per_azimuth()
    heading = poses[a, 2] + scan.azimuths_rad[a]
    r = (k + 0.5) * scan.resolution_m
    return np.column_stack([poses[a, 0] + r * np.cos(heading), poses[a, 1] + r * np.sin(heading)])
