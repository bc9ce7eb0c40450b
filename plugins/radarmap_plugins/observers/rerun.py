"""The ``rerun`` observer: a live view of the run in the Rerun viewer (``rerun-sdk``).

Chosen in the config (``observers: [{type: rerun, save: run.rrd}]``) or with
``radarmap run --view``. On two timelines, ``radar_time`` (each scan's ``timestamp_us``) and
``scan`` (its index), it logs

- ``world/detections``: the scan's detected bins in the map frame, as points (at most
  ``max_points``, thinned evenly beyond);
- ``world/trajectory``: the sensor's path from the previous scan to this one, a line segment
  per scan (the views show every segment up to the time cursor: the trajectory so far);
- ``world/vehicle``: the sensor's pose, as an arrow along its heading;
- ``world/map/mean`` and ``world/map/variance``: the filter's map after the first scan, every
  ``every_scans`` scans after it and after the last, as grid maps placed with the map's origin
  and resolution. The mean is drawn as RViz draws an occupancy grid (P(occupied) 0 to 100 %,
  unobserved cells in the unknown colour), the variance on a colour scale from 0 to 0.25 (the
  largest variance of a probability), unobserved cells at its top. Laying out a whole map can
  cost several scans' work, so a map that falls due is skipped where it would take the maps
  past ``max_map_share`` of the run's time.

The map frame is drawn in a 3-D view seen from above, z up: Rerun's 2-D views put y down, which
would mirror the map, and its ``GridMap`` (raster data with a cell size and the pose of its
lower-left corner) is drawn in 3-D views.

The recording goes to a file (``save``, in the run's output folder), to a running viewer
(``connect``) or to a viewer started for the run (``spawn``), or to a file and one viewer.
Nothing is spawned unless asked, so a run that saves works without a display. Watch a file with
``rerun out/run.rrd``.

``rerun-sdk`` is optional (``pip install 'radarmap[view]'``): without it this plugin registers
:class:`radarmap.Unavailable`, so a config asking for ``rerun`` is told what to install, and
``rerun`` is imported only when the observer is built.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import os
import re
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar

import numpy as np
import radarmap
from radarmap import (
    BuildContext,
    GridSpec,
    MemoryLimitError,
    MissingExtra,
    OccupancyMap,
    ParameterError,
    RunInfo,
    RunSummary,
    Scan,
    StepResult,
    check_range,
    hookimpl,
)
from radarmap.geometry import bin_positions

PACKAGE, EXTRA = "rerun-sdk", "view"
APPLICATION_ID = "radarmap"
TIME_TIMELINE, SCAN_TIMELINE = "radar_time", "scan"
ROOT = "world"
DETECTIONS, TRAJECTORY, VEHICLE = "world/detections", "world/trajectory", "world/vehicle"
MEAN, VARIANCE = "world/map/mean", "world/map/variance"
#: The largest variance of a quantity in [0, 1]: the top of the variance image's colour scale.
VARIANCE_MAX = 0.25
#: The value of an unobserved cell in the mean image (ROS occupancy grids' -1 as a byte).
UNOBSERVED = 255
#: The port a spawned viewer listens on (Rerun's default).
SPAWN_PORT = 9876
#: The map images lie this far below the points and lines (they are drawn in one plane).
MAP_Z_M = -0.05
VEHICLE_ARROW_M = 4.0
#: How long the end of a run waits for the recording to reach its file and viewer.
FLUSH_TIMEOUT_S = 30.0
DETECTION_COLOUR, TRAJECTORY_COLOUR, VEHICLE_COLOUR = (255, 140, 0), (0, 190, 255), (255, 40, 200)
_HOST_PORT = re.compile(r"^(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")


def rerun_missing() -> bool:
    """Whether ``rerun`` cannot be imported, found without importing it (which takes ~1 s)."""
    try:
        return importlib.util.find_spec("rerun") is None
    except (ImportError, ValueError):          # ValueError: sys.modules["rerun"] is None
        return True


def import_rerun() -> ModuleType:
    """``rerun``, or :class:`radarmap.MissingExtra` saying to ``pip install 'radarmap[view]'``."""
    try:
        return importlib.import_module("rerun")
    except ImportError:
        raise MissingExtra("observer 'rerun'", PACKAGE, EXTRA) from None


def display_available() -> bool:
    """Whether a viewer's window can open here: on Linux, an X11 or Wayland display is set."""
    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_url(address: str) -> str:
    """The gRPC URL of a running viewer, from ``HOST:PORT`` or a ``rerun+http(s)://`` URL.

    Raises
    ------
    ParameterError
        For anything else.
    """
    if address.startswith(("rerun+http://", "rerun+https://")):
        return address
    match = _HOST_PORT.match(address)
    if match is None or not 0 < int(match.group(2)) < 65536:
        raise ParameterError("connect", "expected a viewer's HOST:PORT (e.g. 127.0.0.1:9876) or a "
                                        f"rerun+http:// URL, got {address!r}")
    return f"rerun+http://{address}/proxy"


def detection_points_m(scan: Scan, mask: np.ndarray, max_points: int | None = None) -> np.ndarray:
    """Map-frame positions of the detected bins' centres, in the plane z = 0.

    Parameters
    ----------
    scan : Scan
    mask : ndarray of bool, shape (n_azimuths, n_bins)
    max_points : int or None
        At most this many: of more detections, every ``ceil(n / max_points)``-th in scan order.

    Returns
    -------
    ndarray of float32, shape (n_points, 3)
        ``x_m, y_m, 0``.
    """
    detected = np.flatnonzero(mask)
    if max_points is not None and detected.size > max_points:
        mask = np.zeros(mask.shape, dtype=bool)
        mask.flat[detected[:: math.ceil(detected.size / max_points)]] = True
    xy_m = bin_positions(scan, mask)
    points = np.zeros((len(xy_m), 3), dtype=np.float32)
    points[:, :2] = xy_m
    return points


def block_max(layer: np.ndarray, factor: int, fill: float) -> np.ndarray:
    """The maximum over blocks of ``factor x factor`` cells, the edges padded with ``fill``.

    Parameters
    ----------
    layer : ndarray, shape (n_y, n_x)
    factor : int
        ``k >= 1``; 1 returns ``layer`` itself.
    fill : float

    Returns
    -------
    ndarray, shape (ceil(n_y / k), ceil(n_x / k))
    """
    if factor == 1:
        return layer
    n_y, n_x = (math.ceil(n / factor) * factor for n in layer.shape)
    padded = np.full((n_y, n_x), fill, dtype=layer.dtype)
    padded[: layer.shape[0], : layer.shape[1]] = layer
    return padded.reshape(n_y // factor, factor, n_x // factor, factor).max(axis=(1, 3))


def occupancy_percent(occupancy_map: OccupancyMap, factor: int = 1) -> np.ndarray:
    """The mean as an RViz occupancy image: P(occupied) in percent, 255 where unobserved.

    Parameters
    ----------
    occupancy_map : OccupancyMap
    factor : int
        Cells per pixel and axis; a pixel shows its most occupied observed cell.

    Returns
    -------
    ndarray of uint8, shape (ceil(n_y / factor), ceil(n_x / factor))
        Image order: row 0 at the largest y.
    """
    mean = np.where(occupancy_map.observations > 0, occupancy_map.mean, -np.inf)
    mean = block_max(mean, factor, -np.inf)
    percent = np.rint(np.clip(mean, 0.0, 1.0) * 100.0).astype(np.uint8)
    percent[mean == -np.inf] = UNOBSERVED
    return percent[::-1]


def variance_level(occupancy_map: OccupancyMap, factor: int = 1) -> np.ndarray:
    """The variance on 0..255 for 0..``VARIANCE_MAX``; unobserved cells at 255.

    Parameters
    ----------
    occupancy_map : OccupancyMap
    factor : int
        Cells per pixel and axis; a pixel shows its largest variance.

    Returns
    -------
    ndarray of uint8, shape (ceil(n_y / factor), ceil(n_x / factor))
        Image order: row 0 at the largest y.
    """
    variance = np.where(occupancy_map.observations > 0, occupancy_map.variance, np.inf)
    variance = block_max(variance, factor, np.inf)
    return np.rint(np.clip(variance / VARIANCE_MAX, 0.0, 1.0) * 255.0).astype(np.uint8)[::-1]


def cells_per_pixel(shape: tuple[int, int], max_pixels: int) -> int:
    """Cells per image pixel and axis, so that the longest side fits ``max_pixels``."""
    return max(1, math.ceil(max(shape) / max_pixels))


def grid_map(rr: ModuleType, image: np.ndarray, spec: GridSpec, factor: int, colormap: Any) -> Any:
    """A ``rr.GridMap`` of a one-channel byte image whose lower-left corner is the map's origin."""
    height, width = image.shape
    return rr.GridMap(
        data=np.ascontiguousarray(image).tobytes(),
        format=rr.components.ImageFormat(width=width, height=height, color_model="L", channel_datatype="U8"),
        cell_size=spec.resolution_m * factor,
        translation=[spec.origin_m[0], spec.origin_m[1], MAP_Z_M],
        colormap=colormap,
    )


def blueprint(rrb: ModuleType, grid: GridSpec) -> Any:
    """Two views from above, side by side: the mean with the detections, and the variance.

    Both show the trajectory up to the time cursor; they look at the bounded grid's centre
    (the map origin for a growing map).
    """
    if grid.bounded:
        x0, x1, y0, y1 = grid.extent_m()
        centre, height_m = [(x0 + x1) / 2, (y0 + y1) / 2, 0.0], 1.2 * max(x1 - x0, y1 - y0)
    else:
        centre, height_m = [0.0, 0.0, 0.0], 200.0
    eye = rrb.EyeControls3D(position=[centre[0], centre[1], height_m], look_target=centre, eye_up=[0.0, 1.0, 0.0])
    history = [rrb.VisibleTimeRange(timeline, start=rrb.TimeRangeBoundary.infinite(),
                                    end=rrb.TimeRangeBoundary.cursor_relative())
               for timeline in (TIME_TIMELINE, SCAN_TIMELINE)]

    def view(name: str, hidden: list[str]) -> Any:
        return rrb.Spatial3DView(name=name, origin=ROOT, contents=["+ $origin/**", *(f"- /{e}" for e in hidden)],
                                 overrides={TRAJECTORY: history}, eye_controls=eye)

    return rrb.Blueprint(rrb.Horizontal(view("occupancy (mean) and detections", [VARIANCE]),
                                        view("variance", [MEAN, DETECTIONS])))


class RerunView:
    """Logs the run to Rerun: detections, trajectory, and the map every ``every_scans`` scans."""

    name: ClassVar[str] = "rerun"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        save : str or None
            The recording's file, a ``.rrd`` path relative to the run's output folder (or
            absolute); None writes none.
        connect : str or None
            Stream to a running viewer: ``HOST:PORT`` (``rerun`` listens on 9876) or a
            ``rerun+http://`` URL.
        spawn : bool
            Start a viewer on this machine for the run and stream to it (needs a display).
        every_scans : int
            The map falls due after the first scan and every this many scans after it; it is
            always logged after the last.
        max_map_share : float
            A map that falls due is skipped if the maps so far and one more, as costly as the
            last, would take more than this share of the run's time so far (a map is laid out
            whole: on a large map or with a costly filter, ``moment`` or ``particle``, that is
            several scans' work), so that the view never slows the mapping by much; the first
            and the last map are always logged; 1 logs every map that falls due.
        max_map_pixels : int
            The map images' longest side; a larger map is shown with blocks of cells reduced
            to their maximum.
        max_points : int
            Detections shown per scan; of more, every k-th in scan order, ``k = ceil(n /
            max_points)`` (a fixed threshold on a real scan detects some 150 000 bins).
        """

        save: str | None = "run.rrd"
        connect: str | None = None
        spawn: bool = False
        every_scans: int = 10
        max_map_share: float = 0.03
        max_map_pixels: int = 2048
        max_points: int = 20000

        def __post_init__(self) -> None:
            check_range("every_scans", self.every_scans, low=1)
            check_range("max_map_share", self.max_map_share, low=0.0, high=1.0, low_open=True)
            check_range("max_map_pixels", self.max_map_pixels, low=16)
            check_range("max_points", self.max_points, low=1)
            if self.save is not None and (Path(self.save).suffix != ".rrd" or Path(self.save).name == ".rrd"):
                raise ParameterError("save", f"expected a file name ending in .rrd, got {self.save!r}")
            if self.connect is not None:
                viewer_url(self.connect)
            if self.spawn and self.connect is not None:
                raise ParameterError("spawn", "and connect both stream to a viewer: give one (spawn starts one "
                                              "here, connect reaches one already running)")
            if self.save is None and self.connect is None and not self.spawn:
                raise ParameterError("save", "is null and there is no connect or spawn: the view would go "
                                             "nowhere")

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        if params.spawn and not display_available():
            raise ValueError("spawn: there is no display to start a viewer on (DISPLAY and WAYLAND_DISPLAY "
                             "are unset): save the recording and watch it elsewhere with rerun FILE.rrd, or "
                             "connect to a viewer running on another machine")
        self.params = params
        self.rr = import_rerun()
        self.filter: Any = None
        self.recording: Any = None
        self.previous_xy_m: list[float] | None = None
        self.scans_done = 0
        self.map_is_current = False
        self.maps_failed = False
        self.started_s = 0.0
        self.map_time_s = self.last_map_s = 0.0

    def validate(self, pipeline: Any) -> None:
        """Keep the pipeline's filter, whose map the view shows."""
        self.filter = pipeline.filter

    def run_started(self, info: RunInfo) -> None:
        if self.filter is None:
            raise RuntimeError("the rerun view has no filter to show: build it from a config, or call "
                               "validate(pipeline) first")
        rr = self.rr
        self.recording = rr.RecordingStream(APPLICATION_ID)
        self.recording.set_sinks(*self._sinks(info.output_dir), default_blueprint=blueprint(rr.blueprint, info.grid))
        self.recording.log(ROOT, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.previous_xy_m, self.scans_done, self.map_is_current = None, 0, False
        self.started_s, self.map_time_s, self.last_map_s = time.perf_counter(), 0.0, 0.0

    def _sinks(self, output_dir: Path | None) -> list[Any]:
        rr, params = self.rr, self.params
        sinks = []
        if params.save is not None:
            path = Path(output_dir or ".") / params.save
            path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(path)))
        if params.connect is not None:
            sinks.append(rr.GrpcSink(viewer_url(params.connect)))
        if params.spawn:
            self.recording.spawn(port=SPAWN_PORT, connect=False)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{SPAWN_PORT}/proxy"))
        return sinks

    def scan_done(self, step: StepResult) -> None:
        rr, recording, scan = self.rr, self.recording, step.scan
        recording.set_time(TIME_TIMELINE, timestamp=np.datetime64(int(scan.timestamp_us), "us"))
        recording.set_time(SCAN_TIMELINE, sequence=int(scan.index))
        points = detection_points_m(scan, step.detections.mask, self.params.max_points)
        recording.log(DETECTIONS, rr.Points3D(points, radii=rr.components.Radius.ui_points(1.5), colors=DETECTION_COLOUR))
        xy_m = [scan.pose.x_m, scan.pose.y_m]
        segment = [[*(self.previous_xy_m or xy_m), 0.0], [*xy_m, 0.0]]
        recording.log(TRAJECTORY, rr.LineStrips3D([segment], radii=rr.components.Radius.ui_points(2.0),
                                                  colors=TRAJECTORY_COLOUR))
        heading = [VEHICLE_ARROW_M * math.cos(scan.pose.yaw_rad), VEHICLE_ARROW_M * math.sin(scan.pose.yaw_rad), 0.0]
        recording.log(VEHICLE, rr.Arrows3D(origins=[[*xy_m, 0.0]], vectors=[heading], colors=VEHICLE_COLOUR,
                                           radii=rr.components.Radius.ui_points(3.0)))
        self.previous_xy_m = xy_m
        self.scans_done += 1
        self.map_is_current = False
        if (self.scans_done - 1) % self.params.every_scans == 0 and self._within_budget():
            self._log_map()

    def _within_budget(self) -> bool:
        """Whether the maps so far and one more, as costly as the last, stay within ``max_map_share``."""
        if self.params.max_map_share >= 1.0:
            return True
        elapsed_s = time.perf_counter() - self.started_s
        return self.map_time_s + self.last_map_s <= self.params.max_map_share * elapsed_s

    def _log_map(self) -> None:
        if self.maps_failed:
            return
        start = time.perf_counter()
        try:
            self._log_map_images()
        finally:
            self.last_map_s = time.perf_counter() - start
            self.map_time_s += self.last_map_s

    def _log_map_images(self) -> None:
        try:
            occupancy_map = self.filter.map()
        except MemoryLimitError as exc:
            self.maps_failed = True
            warnings.warn(f"rerun view: the map is no longer shown ({exc})", stacklevel=2)
            return
        rr, spec = self.rr, occupancy_map.spec
        factor = cells_per_pixel(spec.shape, self.params.max_map_pixels)
        self.recording.log(MEAN, grid_map(rr, occupancy_percent(occupancy_map, factor), spec, factor,
                                          rr.components.Colormap.RvizMap))
        self.recording.log(VARIANCE, grid_map(rr, variance_level(occupancy_map, factor), spec, factor,
                                              rr.components.Colormap.Viridis))
        self.map_is_current = True

    def run_finished(self, summary: RunSummary) -> None:
        if self.recording is None:
            return
        try:
            if summary.error is None and self.scans_done and not self.map_is_current:
                self._log_map()
        finally:
            self._close()

    def _close(self) -> None:
        """Send what is buffered and close the sinks; a viewer that cannot be reached is a warning."""
        recording, self.recording = self.recording, None
        try:
            recording.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as exc:             # e.g. "gRPC has been unable to connect for 6s"
            warnings.warn(f"rerun view: {exc}", stacklevel=3)
        recording.disconnect()


@hookimpl
def radarmap_observers():
    if rerun_missing():
        return [radarmap.Unavailable(RerunView.name, PACKAGE, EXTRA)]
    return [RerunView]
