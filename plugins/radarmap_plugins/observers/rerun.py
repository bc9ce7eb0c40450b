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

The recording is written by a process of its own (:mod:`.rerun_writer`), started when the run
starts: it imports ``rerun`` and encodes what is logged while the run maps, so this process
only lays out the points and map images and hands them over.

``rerun-sdk`` is optional (``pip install 'radarmap[view]'``): without it this plugin registers
:class:`radarmap.Unavailable`, so a config asking for ``rerun`` is told what to install; this
process never imports ``rerun``.
"""

from __future__ import annotations

import json
import math
import os
import queue
import re
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
import warnings
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import radarmap
from radarmap import (
    BuildContext,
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
from radarmap.files import sync_file, sync_folder
from radarmap.geometry import bin_positions

from .rerun_writer import FLUSH_TIMEOUT_S, encode

PACKAGE, EXTRA = "rerun-sdk", "view"
#: The value of an unobserved cell in the mean image (ROS occupancy grids' -1 as a byte).
UNOBSERVED = 255
#: The largest variance of a quantity in [0, 1]: the top of the variance image's colour scale.
VARIANCE_MAX = 0.25
#: Messages waiting for the recording process at most (the run waits beyond).
QUEUED_MESSAGES = 32
#: How long the end of a run waits for the recording process beyond its flush.
EXIT_TIMEOUT_S = FLUSH_TIMEOUT_S + 30.0
WRITER = Path(__file__).with_name("rerun_writer.py")
_HOST_PORT = re.compile(r"^(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")


def rerun_missing() -> bool:
    """Whether ``rerun`` cannot be imported, found without importing it (which takes ~1 s)."""
    return not radarmap.importable("rerun")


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
        return _checked_url(address)
    match = _HOST_PORT.match(address)
    if match is None or not 0 < int(match.group(2)) < 65536:
        raise ParameterError("connect", "expected a viewer's HOST:PORT (e.g. 127.0.0.1:9876) or a "
                                        f"rerun+http:// URL, got {address!r}")
    return f"rerun+http://{address}/proxy"


def _checked_url(address: str) -> str:
    """A ``rerun+http(s)://HOST[:PORT]/proxy`` (or ``/relay``) URL as the viewer takes it, ``/proxy``
    added where the path is empty; a ParameterError for what rerun refuses (it did so only once its
    writer had started, and the whole recording was lost)."""
    parts = urllib.parse.urlsplit(address)
    try:
        port = parts.port
    except ValueError:
        port = -1
    path = parts.path.rstrip("/") or "/proxy"
    if not parts.hostname or (port is not None and not 0 < port < 65536) or path not in ("/proxy", "/relay") \
            or parts.query or parts.fragment:
        raise ParameterError("connect", "expected a viewer's URL rerun+http://HOST:PORT/proxy (or HOST:PORT), got "
                                        f"{address!r}")
    return urllib.parse.urlunsplit((parts.scheme, parts.netloc, path, "", ""))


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
        if rerun_missing():
            raise MissingExtra("observer 'rerun'", PACKAGE, EXTRA)
        self.params = params
        self.filter: Any = None
        self.process: RecordingProcess | None = None
        self.previous_xy_m: list[float] | None = None
        self.scans_done = 0
        self.last_scan: Scan | None = None
        self.map_is_current = False
        self.maps_failed = False
        self.started_s = 0.0
        self.map_time_s = self.last_map_s = 0.0
        self.recording: tuple[Path, Path] | None = None      # (being written, where it goes)
        self.held = False                    # named at commit(), once the run's outputs are in place

    def output_names(self) -> list[str]:
        """The recording's file, where it is in the output folder (``save`` relative)."""
        save = self.params.save
        return [] if save is None or Path(save).is_absolute() else [Path(save).parts[0]]

    def validate(self, pipeline: Any) -> None:
        """Keep the pipeline's filter, whose map the view shows."""
        self.filter = pipeline.filter

    def run_started(self, info: RunInfo) -> None:
        if self.filter is None:
            raise RuntimeError("the rerun view has no filter to show: build it from a config, or call "
                               "validate(pipeline) first")
        params = self.params
        if self.recording is not None:       # held by a run that was never committed
            self._name_recording(ok=False)
        save = None
        if params.save is not None:
            # written beside under another name, and named at the end: a failed run does not
            # replace an earlier run's recording
            path = Path(info.output_dir or ".") / params.save
            path.parent.mkdir(parents=True, exist_ok=True)
            writing = path.with_name(f".{path.name}.{os.getpid()}.recording")
            self.recording = (writing, path)
            save = str(writing)
        self.process = RecordingProcess()
        self.process.send(encode("start", save=save, connect=None if params.connect is None else viewer_url(params.connect),
                                 spawn=params.spawn, extent_m=[float(v) for v in info.grid.extent_m()] if info.grid.bounded else None))
        self.previous_xy_m, self.scans_done, self.last_scan, self.map_is_current = None, 0, None, False
        self.started_s, self.map_time_s, self.last_map_s = time.perf_counter(), 0.0, 0.0

    def scan_done(self, step: StepResult) -> None:
        scan = step.scan
        points = detection_points_m(scan, step.detections.mask, self.params.max_points)
        xy_m = [float(scan.pose.x_m), float(scan.pose.y_m)]
        self.process.send(encode("scan", (points,), timestamp_us=int(scan.timestamp_us), index=int(scan.index),
                                 segment_m=[self.previous_xy_m or xy_m, xy_m], heading_rad=float(scan.pose.yaw_rad)))
        self.previous_xy_m = xy_m
        self.last_scan = scan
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
        spec = occupancy_map.spec
        factor = cells_per_pixel(spec.shape, self.params.max_map_pixels)
        scan = self.last_scan
        self.process.send(encode("map", (occupancy_percent(occupancy_map, factor), variance_level(occupancy_map, factor)),
                                 timestamp_us=int(scan.timestamp_us), index=int(scan.index),
                                 cell_m=float(spec.resolution_m * factor), origin_m=[float(v) for v in spec.origin_m]))
        self.map_is_current = True

    def run_finished(self, summary: RunSummary) -> None:
        if self.process is None:
            return
        try:
            if summary.error is None and self.scans_done and not self.map_is_current:
                self._log_map()
        finally:
            process, self.process = self.process, None
            for message in process.finish():
                warnings.warn(f"rerun view: {message}", stacklevel=2)
            if summary.error is not None or not self.held:
                self._name_recording(ok=summary.error is None)

    def hold(self) -> None:
        """Keep the recording under its temporary name at the run's end, until :meth:`commit`."""
        self.held = True

    def commit(self, ok: bool) -> None:
        """The run's outputs are in place (``ok``), or it failed after its scans: the recording
        under its name, or as ``NAME.partial.rrd``."""
        self.held = False
        try:
            self._name_recording(ok=ok)
        except OSError as exc:              # the run's own outcome is the one to report
            warnings.warn(f"rerun view: the recording was not named: {exc}", stacklevel=2)

    def _name_recording(self, ok: bool) -> None:
        """The recording under its name, or, for a run that did not finish (an error, Ctrl-C),
        beside it as ``NAME.partial.rrd`` (what it recorded; a resumed run records the rest)."""
        if self.recording is None:
            return
        (writing, path), self.recording = self.recording, None
        if not writing.exists():
            return
        target = path if ok else path.with_name(f"{path.stem}.partial{path.suffix}")
        sync_file(writing)
        os.replace(writing, target)
        sync_folder(target.parent)


class RecordingProcess:
    """The process that writes the recording (``rerun_writer.py``), fed through its standard input.

    Messages are handed to a thread that writes them to the pipe, so the run never waits for the
    process to read (it imports ``rerun`` first) unless ``QUEUED_MESSAGES`` are waiting. A
    process that stops early costs the view, not the run: what it said is reported at the end.
    The process has a process group of its own (a Ctrl-C at the terminal is the run's to
    handle) and is killed if this object goes away unfinished.
    """

    def __init__(self) -> None:
        # -P: the script's folder is not put on sys.path, where ``import rerun`` would find the
        # observer's own module (rerun.py) instead of the package
        self.stderr = tempfile.TemporaryFile()
        self.process = subprocess.Popen([sys.executable, "-P", str(WRITER)], stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, stderr=self.stderr, process_group=0)
        self._kill_if_lost = weakref.finalize(self, self.process.kill)
        self.queue: queue.Queue = queue.Queue(maxsize=QUEUED_MESSAGES)
        self.broken = self.stuck = False
        self.thread = threading.Thread(target=self._write, name="rerun-recording", daemon=True)
        self.thread.start()

    def send(self, parts: list[bytes | memoryview]) -> None:
        if self.broken:
            return
        try:
            self.queue.put(parts, timeout=EXIT_TIMEOUT_S)
        except queue.Full:                          # the process reads nothing: give the view up
            self.broken = self.stuck = True

    def _write(self) -> None:
        stdin = self.process.stdin
        while (parts := self.queue.get()) is not None:
            if self.broken:
                continue
            try:
                for part in parts:
                    stdin.write(part)
                stdin.flush()
            except OSError:                         # the process has stopped: see finish()
                self.broken = True
        try:
            stdin.close()
        except OSError:
            pass

    def finish(self) -> list[str]:
        """Tell the process to finish, wait for it, and return what to warn of."""
        try:
            return self._finish()
        except BaseException:                       # e.g. a second Ctrl-C while waiting
            self.process.kill()
            raise
        finally:
            self._kill_if_lost.detach()
            self.stderr.close()
            self.process.stdout.close()

    def _finish(self) -> list[str]:
        self.send(encode("finish"))
        try:
            self.queue.put(None, timeout=0.0 if self.stuck else EXIT_TIMEOUT_S)
        except queue.Full:
            self.stuck = True
        if self.stuck:                              # its pipe breaks, and the thread drains the queue
            self.process.kill()
            self.queue.put(None)
        self.thread.join(EXIT_TIMEOUT_S)
        try:
            self.process.wait(timeout=EXIT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            return [f"the recording process did not finish within {EXIT_TIMEOUT_S:.0f} s and was stopped"]
        if self.stuck:
            return [f"the recording process took nothing for {EXIT_TIMEOUT_S:.0f} s and was stopped: the "
                    "recording is incomplete"]
        line = self.process.stdout.readline(1 << 16)     # written as the process ends
        if self.process.returncode == 0:
            try:
                return list(json.loads(line)["warnings"])
            except (ValueError, KeyError, TypeError):
                pass
        self.stderr.seek(0)
        said = self.stderr.read().decode(errors="replace").strip()
        last = said.splitlines()[-1] if said else "no message"
        return [f"the recording process failed (exit status {self.process.returncode}): {last}"]


@hookimpl
def radarmap_observers():
    if rerun_missing():
        return [radarmap.Unavailable(RerunView.name, PACKAGE, EXTRA)]
    return [RerunView]
