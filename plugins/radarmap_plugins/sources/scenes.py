"""The simulator's scenes: objects with a radar signature, a vehicle trajectory, ground truth.

World frame: x east, y north, z up, metres. Object SNRs are the mean SNR of a range bin the
object fills across the whole beam; thin objects (lamp posts) return a fraction of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import pairwise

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


def filleted_loop(corners_m: np.ndarray, radius_m: float, lane_offset_m: float = 0.0) -> Path2D:
    """A closed path along a polygon's edges, offset into a lane, its corners rounded by arcs.

    Parameters
    ----------
    corners_m : array_like, shape (n, 2)
        The polygon's corners in driving order; the last edge runs back to the first corner.
        Consecutive edges must turn (neither continue straight nor reverse).
    radius_m : float
        Radius of every corner's arc.
    lane_offset_m : float
        How far to the left of each edge the path runs (positive: drive on the left).

    Returns
    -------
    Path2D
        Starting where the first corner's arc ends, heading along the first edge.

    Raises
    ------
    ValueError
        If an edge is too short for the arcs at its two ends.
    """
    corners = np.asarray(corners_m, dtype=float)
    edges = np.roll(corners, -1, axis=0) - corners
    u_out = edges / np.hypot(edges[:, 0], edges[:, 1])[:, None]
    u_in = np.roll(u_out, 1, axis=0)
    n_out = np.column_stack([-u_out[:, 1], u_out[:, 0]])
    n_in = np.roll(n_out, 1, axis=0)
    cos_turn = np.sum(u_in * u_out, axis=1)
    turn = np.arctan2(u_in[:, 0] * u_out[:, 1] - u_in[:, 1] * u_out[:, 0], cos_turn)
    if np.any(np.abs(turn) < 1e-9) or np.any(np.abs(turn) > math.pi - 1e-6):
        raise ValueError("consecutive edges must turn, neither continue straight nor reverse")
    # the corner of the two offset edges (a mitre)
    vertex = corners + lane_offset_m * (n_in + n_out) / (1.0 + cos_turn)[:, None]
    tangent = radius_m * np.tan(np.abs(turn) / 2.0)
    arc_start = vertex - tangent[:, None] * u_in
    arc_end = vertex + tangent[:, None] * u_out
    centre = arc_start + (np.sign(turn) * radius_m)[:, None] * n_in
    segments: list[tuple] = []
    for k in range(len(corners)):
        j = (k + 1) % len(corners)
        length = float(np.dot(arc_start[j] - arc_end[k], u_out[k]))
        if length < 0.0:
            raise ValueError(f"edge {k} is {-length:.2f} m too short for its corners' arcs")
        segments.append(("line", (float(arc_end[k, 0]), float(arc_end[k, 1])),
                         math.atan2(u_out[k, 1], u_out[k, 0]), length))
        start_angle = math.atan2(arc_start[j, 1] - centre[j, 1], arc_start[j, 0] - centre[j, 0])
        segments.append(("arc", (float(centre[j, 0]), float(centre[j, 1])), radius_m, start_angle,
                         float(turn[j])))
    return Path2D(segments)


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


#: The town's street grid: centrelines of the north-south and the east-west streets, metres.
TOWN_STREETS_X_M = (0.0, 130.0, 280.0, 410.0, 560.0, 700.0)
TOWN_STREETS_Y_M = (0.0, 120.0, 260.0, 390.0)
#: The town's street cross-section: lateral offsets from a street's centreline, metres.
TOWN_LANE_M = 2.0               # the driven lane (on the left)
TOWN_PARKED_CAR_M = 5.0         # parked cars' centres, along the kerb
TOWN_POST_M = 6.2               # lamp posts at the pavement's edge
TOWN_TREE_M = 8.7               # trees on the pavement
TOWN_FRONTAGE_M = 11.0          # the nearest building fronts
TOWN_SETBACK_M = 2.0            # building fronts stand up to this much farther back
TOWN_DEPTH_M = (10.0, 20.0)     # range of building depths
TOWN_TURN_RADIUS_M = 9.0


def _street_objects(rng: np.random.Generator, start_m: tuple[float, float], end_m: tuple[float, float],
                    building_clearance_m: float) -> list[SceneObject]:
    """Buildings, parked cars, trees and lamp posts along both sides of one axis-aligned street.

    Parameters
    ----------
    rng : numpy.random.Generator
    start_m, end_m : tuple of float
        The street's centreline from one intersection's centre to the next's.
    building_clearance_m : float
        Frontage kept free of buildings at each end of the street (the corner belongs to the
        cross street's buildings, or stays open).
    """
    start, end = np.asarray(start_m, dtype=float), np.asarray(end_m, dtype=float)
    length = float(np.hypot(*(end - start)))
    along_x = abs(end[0] - start[0]) > abs(end[1] - start[1])
    u = (end - start) / length
    n = np.array([-u[1], u[0]])
    heading = math.atan2(u[1], u[0])

    def at(s: float, lateral: float) -> tuple[float, float]:
        x, y = start + s * u + lateral * n
        return float(x), float(y)

    def block(s: float, lateral: float, along: float, across: float, snr_db: float) -> SceneObject:
        half = (along / 2, across / 2) if along_x else (across / 2, along / 2)
        return SceneObject("box", at(s, lateral), snr_db, half_size_m=half, multipath=True, label="building")

    objects = []
    clear = 14.0        # no street furniture within this of an intersection's centre
    for side in (-1.0, 1.0):
        s, stop = building_clearance_m + rng.uniform(0.0, 6.0), length - building_clearance_m
        while stop - s > 8.0:
            frontage = min(rng.uniform(12.0, 35.0), stop - s)
            depth, setback = rng.uniform(*TOWN_DEPTH_M), rng.uniform(0.0, TOWN_SETBACK_M)
            objects.append(block(s + frontage / 2, side * (TOWN_FRONTAGE_M + setback + depth / 2), frontage,
                                 depth, 30.0 + rng.uniform(-2.0, 2.0)))
            # now and then an empty lot
            s += frontage + (rng.uniform(12.0, 25.0) if rng.random() < 0.1 else rng.uniform(2.0, 8.0))
        for s in np.arange(clear, length - clear + 1e-9, 6.5):
            if rng.random() < 0.3:
                continue
            objects.append(SceneObject("box", at(s + rng.uniform(-0.5, 0.5), side * TOWN_PARKED_CAR_M),
                                       22.0 + rng.uniform(-3.0, 3.0), half_size_m=(2.25, 0.9),
                                       yaw_rad=heading + rng.normal(0.0, 0.03), multipath=True, label="car"))
        for s in np.arange(clear + 6.0, length - clear - 2.0, 18.0):
            if rng.random() < 0.25:
                continue
            objects.append(SceneObject("circle", at(s + rng.uniform(-2.0, 2.0), side * TOWN_TREE_M), 8.0,
                                       attenuation_db_per_m=2.0, radius_m=float(rng.uniform(1.5, 2.2)),
                                       label="tree"))
        for s in np.arange(clear + 3.0, length - clear, 30.0):
            objects.append(SceneObject("circle", at(s, side * TOWN_POST_M), 22.0, radius_m=0.15,
                                       label="lamp_post"))
    return objects


def town() -> Scene:
    """A town of streets on a grid of blocks, and a drive of 2.67 km through it that closes a loop.

    Six north-south streets (blocks 130 to 150 m wide) cross four east-west ones (120 to 140 m),
    a town 700 m x 390 m between its outer streets. Along both sides of every street stand
    buildings (opaque boxes, walls of 28 to 32 dB, fronts 11 to 13 m from the centreline, with
    gaps and now and then an empty lot), parked cars along the kerbs (19 to 25 dB, about a
    third of the places empty), trees on the pavement (penetrable, 2 dB/m) and lamp posts
    (0.15 m, 22 dB); the street furniture stops 14 m short of every intersection. 1761 objects:
    244 buildings, 878 cars, 347 trees, 292 lamp posts.

    The vehicle drives on the left, 2 m from the centreline, turning on arcs of 9 m. From the
    south-west corner it drives east, turns left up the street at x = 280 m, drives a clockwise
    lobe of 420 m x 260 m to the east (four right turns) back into that street, drives up it
    again in the same lane (the 242 m from y = 11 m to 253 m are driven twice), and closes a
    counter-clockwise lobe of 280 m x 390 m to the west (four left turns in all) at its start
    pose, (11, 2) heading east. 2669 m in all.

    The defaults keep a whole drive to minutes: 10 m/s at the simulator's 4 revolutions a
    second (2.5 m a scan), 1068 scans (the loop once round: the scene sets no scan count, so
    the simulator drives it once at whatever speed is set) of 400 azimuths x 448 bins of 0.25 m
    (112 m range).
    """
    layout = np.random.default_rng(20240611)
    xs, ys = TOWN_STREETS_X_M, TOWN_STREETS_Y_M
    # the buildings at a corner front the east-west street
    deep = TOWN_FRONTAGE_M + TOWN_SETBACK_M + TOWN_DEPTH_M[1]
    objects: list[SceneObject] = []
    for y in ys:
        for x0, x1 in pairwise(xs):
            objects += _street_objects(layout, (x0, y), (x1, y), TOWN_FRONTAGE_M)
    for x in xs:
        for y0, y1 in pairwise(ys):
            objects += _street_objects(layout, (x, y0), (x, y1), deep)
    corners = [(0.0, 0.0), (280.0, 0.0), (280.0, 260.0), (700.0, 260.0), (700.0, 0.0), (280.0, 0.0),
               (280.0, 390.0), (0.0, 390.0)]
    path = filleted_loop(np.array(corners), TOWN_TURN_RADIUS_M, TOWN_LANE_M)
    speed_mps = 10.0
    return Scene(
        objects=objects,
        path=path,
        defaults={"n_azimuths": 400, "n_bins": 448, "resolution_m": 0.25, "leakage_snr_db": None,
                  "speed_mps": speed_mps},
    )


SCENES = {"carpark": carpark, "single_bearing": single_bearing, "town": town}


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
    occupied = np.zeros((n_y, n_x), dtype=bool)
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
        if objects.is_box[i] and objects.yaw_rad[i] == 0.0:
            # an axis-aligned box (a wall, a building): inside is inside in x and in y
            hx, hy = objects.half_size_m[i]
            in_x = (np.abs(xs - cx) <= hx).reshape(-1, supersample)
            in_y = (np.abs(ys - cy) <= hy).reshape(-1, supersample)
            touched = np.outer(in_y.any(axis=1), in_x.any(axis=1))
            filled = np.outer(in_y.all(axis=1), in_x.all(axis=1))
        else:
            px, py = np.meshgrid(xs - cx, ys - cy)
            if objects.is_box[i]:
                c, s = np.cos(objects.yaw_rad[i]), np.sin(objects.yaw_rad[i])
                hx, hy = objects.half_size_m[i]
                inside = (np.abs(c * px + s * py) <= hx) & (np.abs(-s * px + c * py) <= hy)
            else:
                inside = px * px + py * py <= objects.radius_m[i] ** 2
            inside = inside.reshape(iy1 - iy0, supersample, ix1 - ix0, supersample)
            touched, filled = inside.any(axis=(1, 3)), inside.all(axis=(1, 3))
        occupied[iy0:iy1, ix0:ix1] |= touched
        if np.isinf(objects.attenuation_db_per_m[i]):
            solid[iy0:iy1, ix0:ix1] |= filled
    padded = np.pad(occupied, 1, constant_values=False)
    surrounded = padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
    return occupied, ~(solid & surrounded)
