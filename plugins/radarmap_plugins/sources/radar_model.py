"""The simulator's sensor model (the paper's Fig. 3 "sensor model" block), as pure functions.

From a scene of objects with a mean SNR each, it forms the mean SNR of every range bin of every
azimuth (beam sub-rays, occlusion, partial penetration of foliage, near-range leakage and a
multipath ghost), then draws noisy power: complex Gaussian scatterers (Swerling I per bin and
scan), spread in range by a point-spread kernel, plus complex Gaussian noise. A bin of mean SNR
``S`` then has exactly exponential power of mean ``mu (1 + S)``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

OPAQUE = np.inf


@dataclass(frozen=True)
class ObjectArrays:
    """A scene's objects, one entry per object (struct of arrays).

    Attributes
    ----------
    is_box : ndarray of bool, shape (n,)
        Box (rectangle) or circle.
    centre_m : ndarray, shape (n, 2)
    radius_m : ndarray, shape (n,)
        Circles' radius.
    half_size_m : ndarray, shape (n, 2)
        Boxes' half extents along their own x and y axes.
    yaw_rad : ndarray, shape (n,)
        Boxes' orientation.
    snr : ndarray, shape (n,)
        Mean SNR (linear) of a bin the object fills, seen through the whole beam.
    attenuation_db_per_m : ndarray, shape (n,)
        Two-way loss per metre inside the object; ``inf`` for an opaque object, which returns
        from its surface only and hides what lies behind it.
    multipath : ndarray of bool, shape (n,)
        Whether the object's return can come back a second time by a double bounce.
    """

    is_box: np.ndarray
    centre_m: np.ndarray
    radius_m: np.ndarray
    half_size_m: np.ndarray
    yaw_rad: np.ndarray
    snr: np.ndarray
    attenuation_db_per_m: np.ndarray
    multipath: np.ndarray

    def __len__(self) -> int:
        return self.is_box.size

    @property
    def bounding_radius_m(self) -> np.ndarray:
        """Radius of the smallest circle about each centre that holds the object, shape (n,)."""
        return np.where(self.is_box, np.hypot(self.half_size_m[:, 0], self.half_size_m[:, 1]), self.radius_m)

    def take(self, index: np.ndarray) -> ObjectArrays:
        """The objects at ``index`` (integers), in that order."""
        return ObjectArrays(*(getattr(self, f.name)[index] for f in fields(self)))


def objects_in_view(objects: ObjectArrays, origins_m: np.ndarray, headings_rad: np.ndarray,
                    max_range_m: float) -> np.ndarray:
    """Which objects each bundle of rays can meet closer than ``max_range_m``.

    The rays start within the disc that bounds ``origins_m``; a bundle's rays point within the
    interval that bounds its headings. An object is kept for a bundle if its bounding circle,
    grown by the disc's radius, comes within range of the disc's centre and within the
    bundle's interval widened by the circle's angular radius. Every object a ray meets within
    range is kept for its bundle, so tracing the rays against the kept objects gives what
    tracing them against all would.

    Parameters
    ----------
    objects : ObjectArrays
    origins_m : ndarray, shape (n_rays, 2)
    headings_rad : ndarray, shape (n_bundles, n_rays_per_bundle)
    max_range_m : float

    Returns
    -------
    ndarray of bool, shape (n_bundles, n_objects)
    """
    centre = origins_m.mean(axis=0)
    spread = np.sqrt(np.max(np.sum((origins_m - centre) ** 2, axis=1)))
    # slack for rounding: a ray grazing a box's corner must not be lost
    reach = objects.bounding_radius_m * (1.0 + 1e-9) + spread + 1e-6
    offset = objects.centre_m - centre
    distance = np.hypot(offset[:, 0], offset[:, 1])
    outside = distance > reach
    half_angle = np.arcsin(np.where(outside, reach / np.where(outside, distance, 1.0), 1.0))
    bearing = np.arctan2(offset[:, 1], offset[:, 0])
    mid = np.arctan2(np.sin(headings_rad).sum(axis=1), np.cos(headings_rad).sum(axis=1))
    half_width = np.max(np.abs(_wrap(headings_rad - mid[:, None])), axis=1)
    in_sector = np.abs(_wrap(bearing - mid[:, None])) <= half_width[:, None] + half_angle + 1e-9
    return (distance - reach < max_range_m) & (~outside | in_sector)


def candidate_lists(keep: np.ndarray) -> np.ndarray:
    """Each row's kept columns as a list of indices, padded with -1 to the longest.

    Parameters
    ----------
    keep : ndarray of bool, shape (n_rows, n_objects)

    Returns
    -------
    ndarray of int, shape (n_rows, k)
        Increasing indices, then -1; ``k`` is the most kept in a row, and at least 1 when there
        are objects, so that a row that keeps none is a row of -1.
    """
    width = max(1, int(keep.sum(axis=1).max(initial=0)))
    first = np.argsort(~keep, axis=1, kind="stable")[:, :width]
    return np.where(np.take_along_axis(keep, first, axis=1), first, -1)


def _wrap(angle_rad: np.ndarray) -> np.ndarray:
    return np.mod(angle_rad + np.pi, 2.0 * np.pi) - np.pi


def _pair_index(n_rays: int, objects: ObjectArrays, candidates: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Object index of every (ray, candidate) pair, and which pairs are real, shape (n_rays, k)."""
    if candidates is None:
        index = np.broadcast_to(np.arange(len(objects)), (n_rays, len(objects)))
        return index, np.ones(index.shape, dtype=bool)
    return np.maximum(candidates, 0), candidates >= 0


def ray_intervals(origins_m: np.ndarray, directions: np.ndarray, objects: ObjectArrays,
                  candidates: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Where each ray enters and leaves each object (or each of its candidate objects).

    Parameters
    ----------
    origins_m : ndarray, shape (n_rays, 2)
    directions : ndarray, shape (n_rays, 2)
        Unit vectors.
    objects : ObjectArrays
    candidates : ndarray of int, shape (n_rays, k), optional
        The objects each ray is traced against (-1: none), e.g. from :func:`candidate_lists`;
        by default every object.

    Returns
    -------
    t_in, t_out : ndarray, shape (n_rays, n_objects) or (n_rays, k)
        Entry and exit range along the ray (entry clipped to 0 if the ray starts inside);
        ``inf`` for both where the ray misses the object.
    """
    index, real = _pair_index(origins_m.shape[0], objects, candidates)
    rays, slots = np.nonzero(real)
    obj = index[rays, slots]
    d = directions[rays]
    rel = origins_m[rays] - objects.centre_m[obj]

    b = np.sum(rel * d, axis=-1)
    c = np.sum(rel * rel, axis=-1) - objects.radius_m[obj] ** 2
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    circle_near, circle_far = -b - root, -b + root
    circle_hit = (disc >= 0) & (circle_far > 0)

    cos, sin = np.cos(objects.yaw_rad)[obj], np.sin(objects.yaw_rad)[obj]
    # ray origin and direction in each box's own frame
    ox, oy = cos * rel[:, 0] + sin * rel[:, 1], -sin * rel[:, 0] + cos * rel[:, 1]
    dx, dy = cos * d[:, 0] + sin * d[:, 1], -sin * d[:, 0] + cos * d[:, 1]
    hx, hy = objects.half_size_m[obj, 0], objects.half_size_m[obj, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        ax, bx = (-hx - ox) / dx, (hx - ox) / dx
        ay, by = (-hy - oy) / dy, (hy - oy) / dy
    box_near = np.fmax(np.fmin(ax, bx), np.fmin(ay, by))
    box_far = np.fmin(np.fmax(ax, bx), np.fmax(ay, by))
    box_hit = (np.isfinite(box_near) & np.isfinite(box_far) & (box_far >= np.maximum(box_near, 0.0))
               & (box_far > 0))

    is_box = objects.is_box[obj]
    hit = np.where(is_box, box_hit, circle_hit)
    near, far = np.where(is_box, box_near, circle_near), np.where(is_box, box_far, circle_far)
    t_in, t_out = np.full(real.shape, np.inf), np.full(real.shape, np.inf)
    t_in[rays, slots] = np.where(hit, np.maximum(near, 0.0), np.inf)
    t_out[rays, slots] = np.where(hit, far, np.inf)
    return t_in, t_out


def ray_snr_profiles(t_in: np.ndarray, t_out: np.ndarray, objects: ObjectArrays, n_bins: int,
                     resolution_m: float, candidates: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean SNR of every range bin along every ray, with occlusion and foliage penetration.

    An opaque object returns its SNR in the bin of its surface; a penetrable one returns in
    every bin it fills, attenuated by the path already travelled inside it. Everything behind
    an object is weakened by its transmission (zero for opaque objects).

    Parameters
    ----------
    t_in, t_out : ndarray, shape (n_rays, n_objects) or (n_rays, k)
        From :func:`ray_intervals`.
    objects : ObjectArrays
    n_bins : int
    resolution_m : float
    candidates : ndarray of int, shape (n_rays, k), optional
        The candidates ``t_in`` and ``t_out`` were traced against, if any.

    Returns
    -------
    snr : ndarray, shape (n_rays, n_bins)
        Mean SNR (linear) per bin.
    ghost_range_m, ghost_snr : ndarray, shape (n_rays,)
        Range and SNR of the strongest surface return of a multipath object (0 SNR if none).
    """
    n_rays = t_in.shape[0]
    order = np.argsort(t_in, axis=1)
    # the object of every (ray, rank along the ray) pair
    ranked = order if candidates is None else np.take_along_axis(_pair_index(n_rays, objects, candidates)[0],
                                                                 order, axis=1)
    t0 = np.take_along_axis(t_in, order, axis=1)
    t1 = np.take_along_axis(t_out, order, axis=1)
    hit = np.isfinite(t0)
    attenuation = objects.attenuation_db_per_m[ranked]
    opaque = np.isinf(attenuation)
    with np.errstate(invalid="ignore"):
        transmission = np.where(opaque, 0.0, 10.0 ** (-np.where(opaque, 0.0, attenuation) *
                                                      np.where(hit, t1 - t0, 0.0) / 10.0))
    transmission = np.where(hit, transmission, 1.0)
    # what reaches each object: the product of the transmissions of the objects before it
    reach = np.cumprod(np.concatenate([np.ones((n_rays, 1)), transmission[:, :-1]], axis=1), axis=1)
    strength = objects.snr[ranked] * reach
    max_range = n_bins * resolution_m
    visible = hit & (strength > 0) & (t0 < max_range)

    snr = np.zeros(n_rays * n_bins)
    rows = np.broadcast_to(np.arange(n_rays)[:, None], t0.shape)
    first_bin = np.floor(np.where(visible, t0, 0.0) / resolution_m).astype(np.intp)

    surface = visible & opaque
    _accumulate(snr, rows[surface] * n_bins + first_bin[surface], strength[surface])

    volume = visible & ~opaque
    if volume.any():
        r, b0 = rows[volume], first_bin[volume]
        start, stop = t0[volume], t1[volume]
        loss, s = attenuation[volume], strength[volume]
        m = np.arange(int(np.ceil(np.max(stop - start) / resolution_m)) + 1)
        k = b0[:, None] + m
        centre = (k + 0.5) * resolution_m
        inside = ((centre < stop[:, None]) | (m == 0)) & (k < n_bins)
        depth = np.maximum(centre - start[:, None], 0.0)
        values = s[:, None] * 10.0 ** (-loss[:, None] * depth / 10.0)
        _accumulate(snr, (r[:, None] * n_bins + k)[inside], values[inside])

    capable = surface & objects.multipath[ranked]
    ghost_strength = np.where(capable, strength, 0.0)
    best = np.argmax(ghost_strength, axis=1)
    ghost_snr = ghost_strength[np.arange(n_rays), best]
    ghost_range = np.where(ghost_snr > 0, t0[np.arange(n_rays), best], 0.0)
    return snr.reshape(n_rays, n_bins), ghost_range, ghost_snr


def _accumulate(total: np.ndarray, index: np.ndarray, values: np.ndarray) -> None:
    """``total += np.bincount(index, values, minlength=total.size)``, touching only ``index``."""
    touched, slot = np.unique(index, return_inverse=True)
    total[touched] += np.bincount(slot, weights=values, minlength=touched.size)


def beam_offsets(beamwidth_rad: float, n_rays: int) -> tuple[np.ndarray, np.ndarray]:
    """Sub-ray angles across a Gaussian beam of the given 3 dB width, and their power weights.

    The rays span the 3 dB width; the weights (summing to one) follow the two-way Gaussian
    pattern, so an object filling the beam returns its full SNR and a thin one a fraction.
    """
    if n_rays == 1:
        return np.zeros(1), np.ones(1)
    offsets = np.linspace(-0.5, 0.5, n_rays) * beamwidth_rad
    # two-way power pattern exp(-4 ln2 (theta / bw)^2) squared
    weights = np.exp(-8.0 * np.log(2.0) * (offsets / beamwidth_rad) ** 2)
    return offsets, weights / weights.sum()


def add_multipath(snr: np.ndarray, ghost_range_m: np.ndarray, ghost_snr: np.ndarray, loss_db: float,
                  resolution_m: float) -> np.ndarray:
    """Add a double-bounce ghost at twice the range of each row's strongest multipath return.

    Parameters
    ----------
    snr : ndarray, shape (n_rows, n_bins)
    ghost_range_m, ghost_snr : ndarray, shape (n_azimuths,)
        Per row (an azimuth, or one sub-ray of it), the range and SNR of its ghost's source.
    loss_db : float
        How much weaker the ghost is than its source.
    resolution_m : float
    """
    snr = snr.copy()
    n_bins = snr.shape[1]
    k = np.floor(2.0 * ghost_range_m / resolution_m).astype(np.intp)
    ok = (ghost_snr > 0) & (k < n_bins)
    snr[np.flatnonzero(ok), k[ok]] += ghost_snr[ok] * 10.0 ** (-loss_db / 10.0)
    return snr


def leakage_snr(ranges_m: np.ndarray, peak_snr_db: float, scale_m: float = 1.5) -> np.ndarray:
    """Near-range transmitter leakage: ``S0 exp(-r / scale)`` added to every azimuth."""
    return 10.0 ** (peak_snr_db / 10.0) * np.exp(-np.asarray(ranges_m) / scale_m)


def spread_kernel(spread_bins: float) -> np.ndarray:
    """Range point-spread of a return: Gaussian amplitude taps of width ``spread_bins``, peak 1."""
    if spread_bins <= 0:
        return np.ones(1)
    half = int(np.ceil(3.0 * spread_bins))
    m = np.arange(-half, half + 1)
    return np.exp(-0.5 * (m / spread_bins) ** 2)


def expected_snr(mean_snr: np.ndarray, spread_bins: float) -> np.ndarray:
    """Mean SNR per bin after the range spread: the input convolved with the squared kernel.

    Parameters
    ----------
    mean_snr : ndarray, shape (n_azimuths, n_bins)
    spread_bins : float
    """
    from scipy import ndimage

    return ndimage.convolve1d(mean_snr, spread_kernel(spread_bins) ** 2, axis=-1, mode="constant")


def draw_target_power(mean_snr: np.ndarray, spread_bins: float, rng: np.random.Generator,
                      noise: bool = False) -> np.ndarray:
    """Square-law power of the scatterers (Swerling I per bin), spread in range; with ``noise``,
    of the scatterers plus unit-power complex Gaussian noise, added before detection.

    Parameters
    ----------
    mean_snr : ndarray, shape (n_azimuths, n_bins)
        Linear SNR of the scatterers in each bin.
    spread_bins : float
        Width of the range point-spread, in bins.
    rng : numpy.random.Generator
    noise : bool

    Returns
    -------
    ndarray, shape (n_azimuths, n_bins)
        Power in units of the noise power.
    """
    shape = mean_snr.shape
    scale = np.sqrt(mean_snr / 2.0)
    kernel = spread_kernel(spread_bins)
    from scipy import ndimage

    real = ndimage.convolve1d(scale * rng.standard_normal(shape), kernel, axis=-1, mode="constant")
    imag = ndimage.convolve1d(scale * rng.standard_normal(shape), kernel, axis=-1, mode="constant")
    if noise:
        real += np.sqrt(0.5) * rng.standard_normal(shape)
        imag += np.sqrt(0.5) * rng.standard_normal(shape)
    return real * real + imag * imag


def draw_power(mean_snr: np.ndarray, noise_power: float, spread_bins: float,
               rng: np.random.Generator) -> np.ndarray:
    """Noisy power-range spectra in complex Gaussian noise.

    Each bin's scatterers are a complex Gaussian of power ``mean_snr`` (Swerling I), spread in
    range by :func:`spread_kernel`; complex Gaussian noise of unit power is added and the result
    square-law detected and scaled by ``noise_power``. Bin ``k`` then has exponential power of
    mean ``noise_power * (1 + expected_snr(mean_snr)[k])``.

    Returns
    -------
    ndarray, shape (n_azimuths, n_bins)
        Linear power.
    """
    return noise_power * draw_target_power(mean_snr, spread_bins, rng, noise=True)
