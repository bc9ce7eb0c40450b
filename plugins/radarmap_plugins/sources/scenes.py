"""The simulator's scenes: objects with a radar signature, a vehicle trajectory, ground truth.

World frame: x east, y north, z up, metres. Object SNRs are the mean SNR of a range bin the
object fills across the whole beam; thin objects (lamp posts) return a fraction of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from radarmap import GridSpec
from radarmap.geometry import compose, wrap_angle

from .radar_model import OPAQUE, ObjectArrays


@dataclass(frozen=True)
class SceneObject:
    """One object: a circle (``radius_m``) or a box (``half_size_m``, ``yaw_rad``)."""

    kind: str
    centre_m: tuple[float, float]
    snr_db: float
    attenuation_db_per_m: float = OPAQUE
    radius_m: float = 0.0
    half_size_m: tuple[float, float] = (0.0, 0.0)
    yaw_rad: float = 0.0
    multipath: bool = False
    label: str = ""


@dataclass(frozen=True)
class Path2D:
    """A path of straight lines and circular arcs, driven at constant speed.

    Attributes
    ----------
    segments : list of tuple
        ``("line", (x, y), heading_rad, length_m)`` or
        ``("arc", (cx, cy), radius_m, start_angle_rad, sweep_rad)`` (counter-clockwise if
        ``sweep > 0``), each starting where the previous one ends.
    """

    segments: list[tuple]

    @property
    def lengths_m(self) -> np.ndarray:
        return np.array([s[3] if s[0] == "line" else abs(s[4]) * s[2] for s in self.segments])

    @property
    def length_m(self) -> float:
        return float(self.lengths_m.sum())

    def poses(self, distance_m: np.ndarray) -> np.ndarray:
        """Poses ``[x, y, heading]`` at the given distances along the path, shape (n, 3)."""
        distance_m = np.mod(np.asarray(distance_m, dtype=float), self.length_m)
        ends = np.cumsum(self.lengths_m)
        index = np.minimum(np.searchsorted(ends, distance_m, side="right"), len(self.segments) - 1)
        along = distance_m - (ends[index] - self.lengths_m[index])
        out = np.empty((distance_m.size, 3))
        for i, segment in enumerate(self.segments):
            sel = index == i
            s = along[sel]
            if segment[0] == "line":
                (x0, y0), heading = segment[1], segment[2]
                out[sel] = np.column_stack([x0 + s * math.cos(heading), y0 + s * math.sin(heading),
                                            np.full(s.size, heading)])
            else:
                (cx, cy), radius, start, sweep = segment[1:]
                angle = start + np.sign(sweep) * s / radius
                out[sel] = np.column_stack([cx + radius * np.cos(angle), cy + radius * np.sin(angle),
                                            wrap_angle(angle + np.sign(sweep) * math.pi / 2)])
        return out


def rounded_rectangle(x0: float, y0: float, x1: float, y1: float, radius: float) -> Path2D:
    """A counter-clockwise loop around a rectangle, starting at its lower edge heading east."""
    r = radius
    return Path2D([
        ("line", (x0 + r, y0), 0.0, x1 - x0 - 2 * r),
        ("arc", (x1 - r, y0 + r), r, -math.pi / 2, math.pi / 2),
        ("line", (x1, y0 + r), math.pi / 2, y1 - y0 - 2 * r),
        ("arc", (x1 - r, y1 - r), r, 0.0, math.pi / 2),
        ("line", (x1 - r, y1), math.pi, x1 - x0 - 2 * r),
        ("arc", (x0 + r, y1 - r), r, math.pi / 2, math.pi / 2),
        ("line", (x0, y1 - r), -math.pi / 2, y1 - y0 - 2 * r),
        ("arc", (x0 + r, y0 + r), r, math.pi, math.pi / 2),
    ])


@dataclass(frozen=True)
class Scene:
    """Objects, the sensor's path and the radar settings the scene was designed for.

    Attributes
    ----------
    objects : list of SceneObject
    path : Path2D or None
        None keeps the sensor at ``start_pose`` (a static radar).
    start_pose : tuple
        Where a static sensor stands, ``(x, y, yaw)`` in the world frame.
    defaults : dict
        The simulator parameters this scene uses unless the config sets them.
    """

    objects: list[SceneObject]
    path: Path2D | None
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    defaults: dict = field(default_factory=dict)

    def arrays(self, T_frame_world: np.ndarray | None = None) -> ObjectArrays:
        """The objects as arrays, optionally moved into another frame by ``T_frame_world``."""
        objs = self.objects
        centres = np.array([o.centre_m for o in objs], dtype=float).reshape(-1, 2)
        yaws = np.array([o.yaw_rad for o in objs], dtype=float)
        if T_frame_world is not None:
            moved = compose(T_frame_world, np.column_stack([centres, yaws]))
            centres, yaws = moved[:, :2], moved[:, 2]
        return ObjectArrays(
            is_box=np.array([o.kind == "box" for o in objs], dtype=bool),
            centre_m=centres,
            radius_m=np.array([o.radius_m for o in objs], dtype=float),
            half_size_m=np.array([o.half_size_m for o in objs], dtype=float).reshape(-1, 2),
            yaw_rad=yaws,
            snr=10.0 ** (np.array([o.snr_db for o in objs], dtype=float) / 10.0),
            attenuation_db_per_m=np.array([o.attenuation_db_per_m for o in objs], dtype=float),
            multipath=np.array([o.multipath for o in objs], dtype=bool),
        )

    def sensor_poses(self, times_s: np.ndarray, speed_mps: float) -> np.ndarray:
        """World poses of the sensor at ``times_s`` (shape (n,)), shape (n, 3)."""
        times_s = np.asarray(times_s, dtype=float)
        if self.path is None:
            return np.broadcast_to(np.asarray(self.start_pose, dtype=float), (times_s.size, 3)).copy()
        return self.path.poses(times_s * speed_mps)


def _box(x: float, y: float, length: float, width: float, yaw: float, snr_db: float, label: str,
         multipath: bool = True) -> SceneObject:
    return SceneObject("box", (x, y), snr_db, half_size_m=(length / 2, width / 2), yaw_rad=yaw,
                       multipath=multipath, label=label)


def carpark() -> Scene:
    """An outdoor car park: building walls, two rows of parked cars, trees and lamp posts.

    The vehicle drives a counter-clockwise loop of about 247 m around the car rows, turning at
    four corners. Trees are penetrable (volume returns, 2 dB/m two-way loss); lamp posts are
    thin, so they return a fraction of their SNR and are often missed.
    """
    objects = [
        _box(46.0, 42.3, 132.0, 0.6, 0.0, 30.0, "wall"),
        _box(108.3, 11.0, 0.6, 62.0, 0.0, 30.0, "wall"),
    ]
    layout = np.random.default_rng(20070529)
    for row_y in (11.0, 22.0):
        for i, x in enumerate(np.arange(12.0, 85.0, 2.7)):
            if layout.random() < 0.2:
                continue
            snr_db = 22.0 + layout.uniform(-3.0, 3.0)
            objects.append(_box(float(x), row_y, 1.8, 4.5, layout.normal(0.0, 0.03), snr_db, "car"))
    for x in np.arange(0.0, 90.0, 14.0):
        objects.append(SceneObject("circle", (float(x), -12.0), 8.0, attenuation_db_per_m=2.0,
                                   radius_m=float(layout.uniform(1.8, 2.5)), label="tree"))
    for y in (8.0, 20.0, 31.0):
        objects.append(SceneObject("circle", (-12.0, y), 8.0, attenuation_db_per_m=2.0,
                                   radius_m=float(layout.uniform(1.8, 2.5)), label="tree"))
    for x, y in [(15, -5), (40, -5), (65, -5), (90, -5), (20, 16.5), (45, 16.5), (70, 16.5),
                 (25, 38), (55, 38), (85, 38), (101, 16.5)]:
        objects.append(SceneObject("circle", (float(x), float(y)), 22.0, radius_m=0.15, label="lamp_post"))
    return Scene(
        objects=objects,
        path=rounded_rectangle(0.0, 0.0, 95.0, 33.0, 5.0),
        defaults={"n_azimuths": 400, "n_bins": 576, "resolution_m": 0.175, "n_scans": 198,
                  "leakage_snr_db": None},
    )


def single_bearing() -> Scene:
    """The paper's experiment 1: one bearing, K = 800 bins to 200 m, a static radar.

    Two targets and one multipath reflection: a post 0.5 m wide at 47 m, narrower than the
    beam, so it hides only the beam's centre, and a wall at 135 m; the post's double bounce
    comes back from 94 m. Near-range leakage raises the first few metres, as in the paper's
    spectrum.
    """
    objects = [
        _box(47.25, 0.0, 0.5, 0.5, 0.0, 21.0, "post", multipath=True),
        _box(135.25, 0.0, 0.5, 12.0, 0.0, 26.0, "wall", multipath=False),
    ]
    return Scene(
        objects=objects,
        path=None,
        defaults={"n_azimuths": 1, "n_bins": 800, "resolution_m": 0.25, "n_scans": 5,
                  "leakage_snr_db": 18.0, "multipath_loss_db": 6.0},
    )


SCENES = {"carpark": carpark, "single_bearing": single_bearing}


def rasterize(objects: ObjectArrays, grid: GridSpec, supersample: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth occupancy of ``objects`` (already in the map frame) on ``grid``.

    A cell is occupied if any of ``supersample**2`` points spread over it lies inside an
    object, so thin objects are not lost. A cell is not scorable if it lies fully inside an
    opaque object with all four neighbours occupied: no beam can reach it.

    Returns
    -------
    occupied, scorable : ndarray of bool, shape (n_y, n_x)
    """
    n_y, n_x = grid.shape
    res = grid.resolution_m
    coverage = np.zeros((n_y, n_x))
    solid = np.zeros((n_y, n_x), dtype=bool)
    offsets = (np.arange(supersample) + 0.5) / supersample
    for i in range(len(objects)):
        cx, cy = objects.centre_m[i]
        if objects.is_box[i]:
            # half extents of the rotated box's axis-aligned bounding box
            c, s = abs(np.cos(objects.yaw_rad[i])), abs(np.sin(objects.yaw_rad[i]))
            hx, hy = objects.half_size_m[i]
            reach_x, reach_y = c * hx + s * hy, s * hx + c * hy
        else:
            reach_x = reach_y = float(objects.radius_m[i])
        ix0 = max(int(np.floor((cx - reach_x - grid.origin_m[0]) / res)), 0)
        ix1 = min(int(np.ceil((cx + reach_x - grid.origin_m[0]) / res)) + 1, n_x)
        iy0 = max(int(np.floor((cy - reach_y - grid.origin_m[1]) / res)), 0)
        iy1 = min(int(np.ceil((cy + reach_y - grid.origin_m[1]) / res)) + 1, n_y)
        if ix0 >= ix1 or iy0 >= iy1:
            continue
        xs = grid.origin_m[0] + (np.arange(ix0, ix1)[:, None] + offsets).ravel() * res
        ys = grid.origin_m[1] + (np.arange(iy0, iy1)[:, None] + offsets).ravel() * res
        px, py = np.meshgrid(xs - cx, ys - cy)
        if objects.is_box[i]:
            c, s = np.cos(objects.yaw_rad[i]), np.sin(objects.yaw_rad[i])
            hx, hy = objects.half_size_m[i]
            inside = (np.abs(c * px + s * py) <= hx) & (np.abs(-s * px + c * py) <= hy)
        else:
            inside = px * px + py * py <= objects.radius_m[i] ** 2
        frac = inside.reshape(iy1 - iy0, supersample, ix1 - ix0, supersample).mean(axis=(1, 3))
        coverage[iy0:iy1, ix0:ix1] = np.maximum(coverage[iy0:iy1, ix0:ix1], frac)
        if np.isinf(objects.attenuation_db_per_m[i]):
            solid[iy0:iy1, ix0:ix1] |= frac >= 1.0
    occupied = coverage > 0
    padded = np.pad(occupied, 1, constant_values=False)
    surrounded = padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
    return occupied, ~(solid & surrounded)
