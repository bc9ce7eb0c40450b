"""Map and ground-truth files, and resampling ground truth onto a map's grid.

A map is written in four forms, and read back here:

- ``map.npz`` (:func:`write_map_npz`, :func:`read_map_npz`): the whole map, losslessly;
- a folder of map tiles (:func:`write_map_tiles`; :func:`read_map_tiles` for the map or a window
  of it, :func:`iter_map_tiles` tile by tile): the same, losslessly, in square tiles of cells, so
  that a map too large to hold (a city's) can be read a part at a time;
- a nav2 map, ``map.yaml`` + ``map.pgm`` (:func:`read_nav2_map`): the trinary image ROS 2's
  map_server loads;
- PNG figures of a layer (:func:`read_map_png`), whose text chunk georeferences the image, also
  when it is a downsampled overview of a large map.

:func:`read_map` reads a map from the first three, choosing by what the path is. Every reader
raises :class:`~radarmap.DataError`, naming the file and what was expected, for bad input.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
import zipfile
import zlib
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml

from .errors import DataError, ParameterError
from .files import FILE_MODE, atomic_write
from .types import GridSpec, GroundTruth, OccupancyMap

#: How far outside [0, 1] an observed cell's mean may round before a map file is refused.
PROBABILITY_SLACK = 1e-9
#: zlib level of the ``.npz`` files written here. Level 1 deflates a map's float layers about
#: twice as fast as numpy's default (6), for files a few per cent larger.
NPZ_COMPRESSLEVEL = 1


def _file_spec(path: Path, **fields: Any) -> GridSpec:
    """A map file's grid, a bad value (a NaN origin, an infinite or empty extent) an error that
    names the file."""
    try:
        return GridSpec(**fields)
    except ParameterError as exc:
        raise DataError(f"{path}: {exc}") from None


def _spec_from(arrays: dict[str, np.ndarray], shape: tuple[int, int], path: Path) -> GridSpec:
    try:
        resolution = float(np.asarray(arrays["resolution_m"]))
        origin = tuple(float(v) for v in np.asarray(arrays["origin_m"], dtype=float).ravel())
    except (TypeError, ValueError) as exc:
        raise DataError(f"{path}: resolution_m or origin_m is not numeric: {exc}") from exc
    if len(origin) != 2 or not resolution > 0:
        raise DataError(f"{path}: expected resolution_m > 0 and origin_m = (x, y), got {resolution}, {origin}")
    return _file_spec(path, resolution_m=resolution, size_m=(shape[1] * resolution, shape[0] * resolution),
                      origin_m=origin)


def read_arrays(path: str | Path, required: Iterable[str] = ()) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, checking that the ``required`` ones are there.

    Parameters
    ----------
    path : str or Path
    required : iterable of str
        Names of arrays the file must hold.

    Returns
    -------
    dict of str to ndarray
        All the file's arrays, by name, loaded into memory (no pickled objects).

    Raises
    ------
    DataError
        A missing or unreadable file, or a required array missing (naming the file).
    """
    path, required = Path(path), tuple(required)
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise DataError(f"{path}: a single .npy array, expected an .npz archive of named arrays")
        with data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error) as exc:
        raise DataError(f"{path}: not a readable .npz file: {exc}") from exc
    missing = [name for name in required if name not in arrays]
    if missing:
        raise DataError(f"{path}: lacks array(s) {', '.join(missing)}; expected {', '.join(required)}")
    return arrays


def _write_npz(path: str | Path, arrays: Mapping[str, np.ndarray], *,
               compresslevel: int = NPZ_COMPRESSLEVEL) -> Path:
    """Write ``arrays`` as an ``.npz`` file (what :func:`numpy.savez_compressed` writes, at zlib
    level ``compresslevel``; 0 stores them uncompressed), atomically."""
    compression = zipfile.ZIP_DEFLATED if compresslevel > 0 else zipfile.ZIP_STORED

    def write(tmp: str) -> None:
        with zipfile.ZipFile(tmp, "w", compression=compression, compresslevel=compresslevel or None) as archive:
            for name, value in arrays.items():
                with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)

    return atomic_write(path, write)


def write_map_npz(path: str | Path, occupancy_map: OccupancyMap) -> Path:
    """Write ``mean``, ``variance``, ``observations``, ``resolution_m``, ``origin_m``, the
    ``variance_meaning`` and every extra layer (as ``layer_<name>``)."""
    arrays = {
        "mean": np.asarray(occupancy_map.mean, dtype=np.float64),          # no copy when float64
        "variance": np.asarray(occupancy_map.variance, dtype=np.float64),
        "observations": occupancy_map.observations.astype(np.int32),
        "resolution_m": np.float64(occupancy_map.spec.resolution_m),
        "origin_m": np.asarray(occupancy_map.spec.origin_m, dtype=np.float64),
        "variance_meaning": np.str_(occupancy_map.variance_meaning),
        **{f"layer_{name}": layer for name, layer in occupancy_map.layers.items()},
    }
    return _write_npz(path, arrays)


def read_map_npz(path: str | Path) -> OccupancyMap:
    """Read a map written by :func:`write_map_npz`."""
    path = Path(path)
    arrays = read_arrays(path, ("mean", "variance", "observations", "resolution_m", "origin_m"))
    mean = arrays["mean"].astype(float, copy=False)
    if mean.ndim != 2:
        raise DataError(f"{path}: mean has shape {mean.shape}, expected a 2-D grid")
    spec = _spec_from(arrays, mean.shape, path)
    layers = {name[len("layer_"):]: value for name, value in arrays.items() if name.startswith("layer_")}
    try:
        occupancy = OccupancyMap(spec, mean, arrays["variance"].astype(float, copy=False),
                                 arrays["observations"].astype(int, copy=False),
                                 str(arrays.get("variance_meaning", "unknown")), layers)
    except ValueError as exc:
        raise DataError(f"{path}: {exc}") from exc
    # an observed cell's mean is a probability (to rounding): NaN or 1.5 there would be scored
    bad = (occupancy.observations > 0) & ~((mean >= -PROBABILITY_SLACK) & (mean <= 1.0 + PROBABILITY_SLACK))
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise DataError(f"{path}: mean is {mean[row, col]} at the observed cell (row {row}, column {col}) and "
                        f"{int(bad.sum()) - 1} more; expected probabilities in [0, 1]")
    return occupancy


def write_truth_npz(path: str | Path, truth: GroundTruth) -> Path:
    """Write ``occupied``, ``scorable``, ``resolution_m`` and ``origin_m``."""
    arrays = {
        "occupied": truth.occupied.astype(bool),
        "scorable": truth.scorable.astype(bool),
        "resolution_m": np.float64(truth.spec.resolution_m),
        "origin_m": np.asarray(truth.spec.origin_m, dtype=np.float64),
    }
    return _write_npz(path, arrays)


def read_truth_npz(path: str | Path) -> GroundTruth:
    """Read a ground truth; ``scorable`` defaults to every cell when the file lacks it."""
    path = Path(path)
    arrays = read_arrays(path, ("occupied", "resolution_m", "origin_m"))
    occupied = arrays["occupied"].astype(bool)
    if occupied.ndim != 2:
        raise DataError(f"{path}: occupied has shape {occupied.shape}, expected a 2-D grid")
    scorable = arrays.get("scorable", np.ones_like(occupied)).astype(bool)
    spec = _spec_from(arrays, occupied.shape, path)
    try:
        return GroundTruth(spec, occupied, scorable)
    except ValueError as exc:
        raise DataError(f"{path}: {exc}") from exc


def resample_truth(truth: GroundTruth, grid: GridSpec) -> GroundTruth:
    """Ground truth on another grid.

    A target cell is occupied if any truth cell whose centre lies in it is occupied (so a
    thin object is not lost when the map is coarser), and scorable if any such cell is; where no
    truth centre falls in a target cell (a finer map), the truth cell under its centre is used.
    Target cells outside the truth's extent are neither occupied nor scorable.
    """
    if truth.spec == grid:
        return truth
    n_y, n_x = grid.shape
    tx, ty = truth.spec.cell_centres()
    ix = np.floor((tx - grid.origin_m[0]) / grid.resolution_m).astype(np.intp)
    iy = np.floor((ty - grid.origin_m[1]) / grid.resolution_m).astype(np.intp)
    iyy, ixx = np.meshgrid(iy, ix, indexing="ij")
    inside = (ixx >= 0) & (ixx < n_x) & (iyy >= 0) & (iyy < n_y)
    flat = (iyy * n_x + ixx)[inside]
    hits = np.bincount(flat, minlength=grid.n_cells)
    occupied = np.bincount(flat, weights=truth.occupied[inside], minlength=grid.n_cells) > 0
    scorable = np.bincount(flat, weights=truth.scorable[inside], minlength=grid.n_cells) > 0

    empty = hits == 0
    if empty.any():
        gx, gy = grid.cell_centres()
        gxx, gyy = np.meshgrid(gx, gy)
        jx = np.floor((gxx.ravel() - truth.spec.origin_m[0]) / truth.spec.resolution_m).astype(np.intp)
        jy = np.floor((gyy.ravel() - truth.spec.origin_m[1]) / truth.spec.resolution_m).astype(np.intp)
        t_y, t_x = truth.spec.shape
        ok = empty & (jx >= 0) & (jx < t_x) & (jy >= 0) & (jy < t_y)
        occupied[ok] = truth.occupied[jy[ok], jx[ok]]
        scorable[ok] = truth.scorable[jy[ok], jx[ok]]
    return GroundTruth(grid, occupied.reshape(grid.shape), scorable.reshape(grid.shape))


def move_truth(truth: GroundTruth, pose: np.ndarray, grid: GridSpec) -> GroundTruth:
    """Ground truth seen from another frame, on ``grid``.

    For a map whose frame is not the truth's (poses from odometry, anchored at the first scan),
    each cell of ``grid`` takes the truth cell under its centre moved by ``pose``.

    Parameters
    ----------
    truth : GroundTruth
    pose : ndarray, shape (3,)
        ``[x_m, y_m, yaw_rad]``: the map's frame in the truth's.
    grid : GridSpec
        The map's grid.

    Returns
    -------
    GroundTruth
        Cells whose moved centre falls outside the truth's extent are neither occupied nor scorable.
    """
    gx, gy = grid.cell_centres()
    gxx, gyy = np.meshgrid(gx, gy)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    wx, wy = pose[0] + c * gxx - s * gyy, pose[1] + s * gxx + c * gyy
    jx = np.floor((wx - truth.spec.origin_m[0]) / truth.spec.resolution_m).astype(np.intp)
    jy = np.floor((wy - truth.spec.origin_m[1]) / truth.spec.resolution_m).astype(np.intp)
    t_y, t_x = truth.spec.shape
    ok = (jx >= 0) & (jx < t_x) & (jy >= 0) & (jy < t_y)
    occupied, scorable = np.zeros(grid.shape, bool), np.zeros(grid.shape, bool)
    occupied[ok], scorable[ok] = truth.occupied[jy[ok], jx[ok]], truth.scorable[jy[ok], jx[ok]]
    return GroundTruth(grid, occupied, scorable)


# --- map tiles: a folder of .npz tiles and their index.json --------------------------------

#: The index file of a map tile folder, the format it declares and the version written here.
TILES_INDEX = "index.json"
TILES_FORMAT = "radarmap-map-tiles"
TILES_FORMAT_VERSION = 1
#: Fill values recorded when the map has no never-observed cell to take them from.
_DEFAULT_FILL = {"mean": 0.5, "variance": 0.0, "observations": 0}
_TILE_LAYOUT = ("Tile (tile_x, tile_y) holds the map's rows tile_y*tile_cells .. +tile_cells (row 0 at the "
                "lowest y) and columns tile_x*tile_cells .. +tile_cells (column 0 at the lowest x), cut at the "
                "map's edge; its lower-left corner is origin_m + tile_cells*resolution_m*(tile_x, tile_y). Each "
                "tile file is an .npz holding every array in 'arrays' (layers as layer_<name>). Tiles not listed "
                "hold no observed cell: every cell of them has the 'fill' values.")
_TILE_FILE_PATTERN = re.compile(r"^tile_x\d+_y\d+\.npz$")


class MapTile(NamedTuple):
    """One tile of a map tile folder, as :func:`iter_map_tiles` yields it.

    Attributes
    ----------
    tile_x, tile_y : int
        Tile coordinates: the tile holds columns ``tile_x * tile_cells ...`` and rows
        ``tile_y * tile_cells ...`` of the map (row 0 at the lowest y).
    spec : GridSpec
        The tile's own grid: the map's resolution, the tile's extent and lower-left corner.
    arrays : dict of str to ndarray
        ``mean``, ``variance``, ``observations`` and ``layer_<name>`` per extra layer, each of
        shape ``spec.shape`` (edge tiles are cut at the map's edge), in the map's dtypes.
    """

    tile_x: int
    tile_y: int
    spec: GridSpec
    arrays: dict[str, np.ndarray]


@dataclass(frozen=True)
class _TileIndex:
    """A validated ``index.json``: the map's grid, the arrays' dtypes and fills, the tiles."""

    path: Path
    spec: GridSpec
    tile_cells: int
    variance_meaning: str
    layers: tuple[str, ...]
    dtypes: dict[str, np.dtype]
    fill: dict[str, Any]
    tiles: tuple[tuple[int, int, str], ...]

    @property
    def folder(self) -> Path:
        return self.path.parent


def tile_counts(shape: tuple[int, int], tile_cells: int) -> tuple[int, int]:
    """Tiles per axis, ``(n_tiles_y, n_tiles_x)``, of a grid of ``shape = (n_y, n_x)`` cells."""
    return -(-shape[0] // tile_cells), -(-shape[1] // tile_cells)


def _tile_window(tile_x: int, tile_y: int, tile_cells: int, shape: tuple[int, int]) -> tuple[slice, slice]:
    """The map's ``(rows, columns)`` a tile holds."""
    y0, x0 = tile_y * tile_cells, tile_x * tile_cells
    return slice(y0, min(y0 + tile_cells, shape[0])), slice(x0, min(x0 + tile_cells, shape[1]))


def _all_tiles(shape: tuple[int, int], tile_cells: int) -> Iterator[tuple[int, int]]:
    """Every tile's ``(tile_x, tile_y)``, row by row from the lowest y."""
    n_tiles_y, n_tiles_x = tile_counts(shape, tile_cells)
    for tile_y in range(n_tiles_y):
        for tile_x in range(n_tiles_x):
            yield tile_x, tile_y


def _tile_file(tile_x: int, tile_y: int) -> str:
    return f"tile_x{tile_x:04d}_y{tile_y:04d}.npz"


def _map_arrays(occupancy_map: OccupancyMap) -> dict[str, np.ndarray]:
    """The map's arrays under their file names (no copies)."""
    arrays = {"mean": occupancy_map.mean, "variance": occupancy_map.variance,
              "observations": occupancy_map.observations,
              **{f"layer_{name}": layer for name, layer in occupancy_map.layers.items()}}
    arrays = {name: np.asarray(value) for name, value in arrays.items()}
    for name, value in arrays.items():
        if value.dtype.kind not in "biuf":
            raise DataError(f"map array {name!r} has dtype {value.dtype}; map tiles hold bool, integer and "
                            "float arrays")
    return arrays


def _fill_values(arrays: Mapping[str, np.ndarray], tile_cells: int) -> dict[str, Any]:
    """Every array's value at the first never-observed cell (tile by tile), else the defaults.

    Returns
    -------
    dict of str to bool, int or float
        Plain Python values, exactly the array's values (float32 widens to float64 exactly).
    """
    observations = arrays["observations"]
    for tile_x, tile_y in _all_tiles(observations.shape, tile_cells):
        window = _tile_window(tile_x, tile_y, tile_cells, observations.shape)
        unseen = observations[window] <= 0
        if unseen.any():
            cell = np.unravel_index(int(np.argmax(unseen)), unseen.shape)
            return {name: value[window][cell].item() for name, value in arrays.items()}
    return {name: np.asarray(_DEFAULT_FILL.get(name, 0)).astype(value.dtype).item()
            for name, value in arrays.items()}


def _holds_only(tile: Mapping[str, np.ndarray], fill: Mapping[str, Any]) -> bool:
    """Whether every cell of a tile has the fill values (NaN matching NaN)."""
    for name, values in tile.items():
        value = fill[name]
        same = np.isnan(values) if isinstance(value, float) and math.isnan(value) else values == value
        if not same.all():
            return False
    return True


def _tile_needed(tile: Mapping[str, np.ndarray], fill: Mapping[str, Any]) -> bool:
    """A tile is written if it holds an observed cell, or (never, for a filter's prior) a cell
    differing from the fill values, so that the folder always reads back equal to the map."""
    return bool((tile["observations"] > 0).any()) or not _holds_only(tile, fill)


def _tile_index_text(occupancy_map: OccupancyMap, arrays: Mapping[str, np.ndarray], fill: Mapping[str, Any],
                     tile_cells: int, tiles: list[dict[str, Any]]) -> str:
    spec = occupancy_map.spec
    index = {
        "format": TILES_FORMAT,
        "format_version": TILES_FORMAT_VERSION,
        "resolution_m": float(spec.resolution_m),
        "origin_m": [float(v) for v in spec.origin_m],
        "size_m": [float(v) for v in spec.size_m],
        "shape": list(spec.shape),
        "tile_cells": tile_cells,
        "variance_meaning": occupancy_map.variance_meaning,
        "layers": list(occupancy_map.layers),
        "arrays": {name: {"dtype": value.dtype.str, "fill": fill[name]} for name, value in arrays.items()},
        "layout": _TILE_LAYOUT,
    }
    head = json.dumps(index, indent=1)[:-2]           # one tile a line, below the rest
    lines = ",\n".join(f"  {json.dumps(tile)}" for tile in tiles)
    return f'{head},\n "tiles": [\n{lines}\n ]\n}}\n' if tiles else f'{head},\n "tiles": []\n}}\n'


def write_map_tiles(folder: str | Path, occupancy_map: OccupancyMap, *, tile_cells: int = 256,
                    compresslevel: int = NPZ_COMPRESSLEVEL) -> Path:
    """Write a map as a folder of square tiles of cells and an ``index.json``, atomically.

    Parameters
    ----------
    folder : str or Path
        The folder to write; a map tile folder already there is replaced, anything else there
        is an error.
    occupancy_map : OccupancyMap
        The map; its arrays are read a tile at a time, never copied whole.
    tile_cells : int
        Edge of a tile, in cells; edge tiles are cut at the map's edge.
    compresslevel : int
        zlib level of the tile files (0: stored uncompressed).

    Returns
    -------
    Path
        ``folder``.

    Notes
    -----
    One ``.npz`` per tile that holds an observed cell; the others are not written, and a reader
    fills them with the ``fill`` values of ``index.json``: the values of a never-observed cell of
    the map (the filter's prior), or mean 0.5, variance 0 and layers 0 when every cell was
    observed. The tiles and then the index are written into a hidden folder beside ``folder``,
    which is renamed to ``folder`` only when all are written.
    """
    if not (isinstance(tile_cells, int) and tile_cells >= 1):
        raise ValueError(f"tile_cells must be a positive integer, got {tile_cells!r}")
    folder = Path(folder)
    arrays = _map_arrays(occupancy_map)
    shape = occupancy_map.spec.shape
    fill = _fill_values(arrays, tile_cells)
    with _staged_folder(folder) as stage:
        tiles = []
        for tile_x, tile_y in _all_tiles(shape, tile_cells):
            window = _tile_window(tile_x, tile_y, tile_cells, shape)
            tile = {name: value[window] for name, value in arrays.items()}
            if _tile_needed(tile, fill):
                name = _tile_file(tile_x, tile_y)
                _write_npz(stage / name, tile, compresslevel=compresslevel)
                tiles.append({"tile_x": tile_x, "tile_y": tile_y, "file": name})
        text = _tile_index_text(occupancy_map, arrays, fill, tile_cells, tiles)
        atomic_write(stage / TILES_INDEX, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    return folder


#: Folders are created with the permissions ``mkdir`` would give them (mkdtemp's are 0700).
_FOLDER_MODE = FILE_MODE | (FILE_MODE & 0o444) >> 2


@contextmanager
def _staged_folder(folder: Path) -> Iterator[Path]:
    """A hidden folder beside ``folder`` that becomes ``folder`` when the block succeeds.

    An existing map tile folder is replaced (renamed aside, then removed); on any error the
    staged folder is removed and ``folder`` is left as it was.
    """
    if folder.is_symlink() or folder.exists() and not folder.is_dir():
        raise DataError(f"{folder}: exists and is not a folder; cannot write map tiles there")
    if folder.is_dir() and any(folder.iterdir()) and not (folder / TILES_INDEX).is_file():
        raise DataError(f"{folder}: is a folder that is not empty and holds no {TILES_INDEX}; "
                        "not replacing it with map tiles")
    stage = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    try:
        os.chmod(stage, _FOLDER_MODE)
        yield stage
        _replace_folder(stage, folder)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise


def _replace_folder(stage: Path, folder: Path) -> None:
    if not folder.exists() or not any(folder.iterdir()):
        os.replace(stage, folder)              # a rename onto an empty folder replaces it
        return
    aside = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".old", dir=folder.parent))
    os.replace(folder, aside)
    try:
        os.replace(stage, folder)
    except BaseException:
        os.replace(aside, folder)
        raise
    shutil.rmtree(aside, ignore_errors=True)


def _bad_field(path: Path, key: str, value: Any, expected: str) -> DataError:
    return DataError(f"{path}: {key} is {value!r}; expected {expected}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _pair(meta: Mapping[str, Any], key: str, path: Path, *, positive: bool = False) -> tuple[float, float]:
    value = meta.get(key)
    if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)
            and (not positive or all(v > 0 for v in value))):
        raise _bad_field(path, key, value, f"a list of two {'positive ' if positive else ''}numbers (x, y)")
    return float(value[0]), float(value[1])


def _load_index_json(folder: Path) -> tuple[Path, dict[str, Any]]:
    path = folder / TILES_INDEX
    if not folder.is_dir():
        raise DataError(f"{folder}: no such folder; expected a map tile folder written by the tiles exporter")
    if not path.is_file():
        raise DataError(f"{path}: no such file; expected the index of a map tile folder written by the "
                        "tiles exporter")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not a readable JSON file: {exc}") from exc
    if not isinstance(meta, dict):
        raise DataError(f"{path}: holds a {type(meta).__name__}; expected a JSON object")
    if meta.get("format") != TILES_FORMAT:
        raise _bad_field(path, "format", meta.get("format"), repr(TILES_FORMAT))
    if meta.get("format_version") != TILES_FORMAT_VERSION:
        raise DataError(f"{path}: format_version {meta.get('format_version')!r}; this radarmap reads map tiles "
                        f"of format_version {TILES_FORMAT_VERSION}")
    return path, meta


def _index_spec(meta: Mapping[str, Any], path: Path) -> GridSpec:
    resolution = meta.get("resolution_m")
    if not (_is_number(resolution) and resolution > 0):
        raise _bad_field(path, "resolution_m", resolution, "a number > 0")
    origin, size = _pair(meta, "origin_m", path), _pair(meta, "size_m", path, positive=True)
    shape = meta.get("shape")
    if not (isinstance(shape, list) and len(shape) == 2 and all(_is_int(v) and v >= 1 for v in shape)):
        raise _bad_field(path, "shape", shape, "[n_y, n_x], positive integers")
    spec = _file_spec(path, resolution_m=float(resolution), size_m=size, origin_m=origin)
    if spec.shape != tuple(shape):
        raise DataError(f"{path}: size_m {list(size)} at resolution_m {resolution} makes {list(spec.shape)} "
                        f"cells, but shape is {shape}")
    return spec


def _index_arrays(meta: Mapping[str, Any], path: Path) -> tuple[tuple[str, ...], dict[str, np.dtype], dict[str, Any]]:
    layers, arrays = meta.get("layers"), meta.get("arrays")
    if not (isinstance(layers, list) and all(isinstance(name, str) for name in layers)):
        raise _bad_field(path, "layers", layers, "a list of layer names")
    names = ("mean", "variance", "observations", *(f"layer_{name}" for name in layers))
    if not (isinstance(arrays, dict) and all(isinstance(arrays.get(name), dict) for name in names)):
        raise _bad_field(path, "arrays", arrays, f"an object with a {{dtype, fill}} entry for each of {list(names)}")
    dtypes, fill = {}, {}
    for name in names:
        entry = arrays[name]
        if not isinstance(entry.get("fill"), (bool, int, float)):
            raise _bad_field(path, f"arrays.{name}.fill", entry.get("fill"), "a number (or true/false)")
        try:
            dtypes[name] = np.dtype(entry.get("dtype"))
            fill[name] = np.array(entry.get("fill"), dtype=dtypes[name]).item()
        except (TypeError, ValueError, OverflowError) as exc:
            raise _bad_field(path, f"arrays.{name}", entry, "a numeric dtype and a fill value of that dtype") from exc
        if dtypes[name].kind not in "biuf":
            raise _bad_field(path, f"arrays.{name}.dtype", entry.get("dtype"), "a bool, integer or float dtype")
    return tuple(layers), dtypes, fill


def _index_tiles(meta: Mapping[str, Any], path: Path, shape: tuple[int, int],
                 tile_cells: int) -> tuple[tuple[int, int, str], ...]:
    tiles, (n_tiles_y, n_tiles_x) = meta.get("tiles"), tile_counts(shape, tile_cells)
    if not isinstance(tiles, list):
        raise _bad_field(path, "tiles", type(tiles).__name__, "a list of {tile_x, tile_y, file}")
    found: dict[tuple[int, int], str] = {}
    for i, tile in enumerate(tiles):
        ok = (isinstance(tile, dict) and _is_int(tile.get("tile_x")) and _is_int(tile.get("tile_y"))
              and isinstance(tile.get("file"), str) and _TILE_FILE_PATTERN.match(tile["file"]))
        if not ok:
            raise _bad_field(path, f"tiles[{i}]", tile, "{tile_x: int, tile_y: int, file: 'tile_x<i>_y<j>.npz'}")
        key = tile["tile_x"], tile["tile_y"]
        if not (0 <= key[0] < n_tiles_x and 0 <= key[1] < n_tiles_y):
            raise DataError(f"{path}: tiles[{i}] is tile {key}, outside the {n_tiles_x} x {n_tiles_y} tiles of a "
                            f"{shape[1]} x {shape[0]} cell map in tiles of {tile_cells}")
        if key in found:
            raise DataError(f"{path}: tiles[{i}]: tile {key} is listed twice")
        found[key] = tile["file"]
    return tuple((tile_x, tile_y, file) for (tile_x, tile_y), file in found.items())


def _read_tile_index(folder: str | Path) -> _TileIndex:
    """Read and check a map tile folder's ``index.json``."""
    path, meta = _load_index_json(Path(folder))
    spec = _index_spec(meta, path)
    tile_cells = meta.get("tile_cells")
    if not (_is_int(tile_cells) and tile_cells >= 1):
        raise _bad_field(path, "tile_cells", tile_cells, "a positive integer")
    meaning = meta.get("variance_meaning", "unknown")
    layers, dtypes, fill = _index_arrays(meta, path)
    tiles = _index_tiles(meta, path, spec.shape, tile_cells)
    return _TileIndex(path, spec, tile_cells, str(meaning), layers, dtypes, fill, tiles)


def _tile_spec(index: _TileIndex, tile_x: int, tile_y: int) -> GridSpec:
    rows, cols = _tile_window(tile_x, tile_y, index.tile_cells, index.spec.shape)
    resolution, (x0, y0) = index.spec.resolution_m, index.spec.origin_m
    return GridSpec(resolution_m=resolution,
                    size_m=((cols.stop - cols.start) * resolution, (rows.stop - rows.start) * resolution),
                    origin_m=(x0 + cols.start * resolution, y0 + rows.start * resolution))


def _read_tile(index: _TileIndex, tile_x: int, tile_y: int, file: str) -> dict[str, np.ndarray]:
    """One tile's arrays, checked against the index: every array there, of the tile's shape."""
    path = index.folder / file
    if not path.is_file():
        raise DataError(f"{path}: no such file; {index.path.name} lists it as tile ({tile_x}, {tile_y})")
    arrays = read_arrays(path, index.dtypes)
    rows, cols = _tile_window(tile_x, tile_y, index.tile_cells, index.spec.shape)
    expected = (rows.stop - rows.start, cols.stop - cols.start)
    tile = {}
    for name, dtype in index.dtypes.items():
        if arrays[name].shape != expected:
            n_y, n_x = index.spec.shape
            raise DataError(f"{path}: {name} has shape {arrays[name].shape}, expected {expected} for tile "
                            f"({tile_x}, {tile_y}) of a {n_x} x {n_y} cell map in tiles of {index.tile_cells}")
        tile[name] = arrays[name].astype(dtype, copy=False)
    return tile


def iter_map_tiles(folder: str | Path) -> Iterator[MapTile]:
    """The tiles of a map tile folder, one at a time, without reading the whole map.

    Parameters
    ----------
    folder : str or Path
        A folder written by :func:`write_map_tiles` (the ``tiles`` exporter).

    Returns
    -------
    iterator of MapTile
        The written tiles (those holding an observed cell), in the order of ``index.json``
        (row by row from the lowest y). Tiles not written hold only the fill values.

    Raises
    ------
    DataError
        At once for a missing or bad ``index.json``; while iterating, for a tile file that is
        missing, unreadable, lacks an array or has the wrong shape (naming the file).
    """
    index = _read_tile_index(folder)
    return (MapTile(tile_x, tile_y, _tile_spec(index, tile_x, tile_y), _read_tile(index, tile_x, tile_y, file))
            for tile_x, tile_y, file in index.tiles)


def _region_window(index: _TileIndex, region_m: tuple[float, float, float, float]) -> tuple[slice, slice]:
    """The map's ``(rows, columns)`` of the cells overlapping ``region_m``."""
    try:
        x_min, x_max, y_min, y_max = (float(v) for v in region_m)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{index.folder}: region_m {region_m!r}: expected (x_min, x_max, y_min, y_max) "
                        "in metres") from exc
    resolution, (x0, y0), (n_y, n_x) = index.spec.resolution_m, index.spec.origin_m, index.spec.shape

    def cells(low: float, high: float, start: float, n: int) -> slice:
        first = max(0, math.floor((low - start) / resolution + 1e-9))
        stop = min(n, math.ceil((high - start) / resolution - 1e-9))
        return slice(first, max(first, stop))

    rows, cols = cells(y_min, y_max, y0, n_y), cells(x_min, x_max, x0, n_x)
    if rows.stop <= rows.start or cols.stop <= cols.start:
        extent = tuple(round(v, 6) for v in index.spec.extent_m())
        raise DataError(f"{index.folder}: region_m {tuple(region_m)} does not overlap the map's extent "
                        f"(x_min, x_max, y_min, y_max) = {extent}")
    return rows, cols


def _overlap(a: slice, b: slice) -> slice:
    return slice(max(a.start, b.start), min(a.stop, b.stop))


def read_map_tiles(folder: str | Path, *, region_m: tuple[float, float, float, float] | None = None) -> OccupancyMap:
    """Read a map tile folder: the whole map, or the cells overlapping a window.

    Parameters
    ----------
    folder : str or Path
        A folder written by :func:`write_map_tiles` (the ``tiles`` exporter).
    region_m : tuple of float or None
        ``(x_min, x_max, y_min, y_max)`` in metres, map frame: read only the cells overlapping
        this window (clipped to the map), and only the tiles they lie in. None: the whole map.

    Returns
    -------
    OccupancyMap
        In the dtypes the map had; tiles not written are filled with the index's fill values.
        The whole map's ``spec`` is the one written; a window's has the window's extent.

    Raises
    ------
    DataError
        A missing or bad ``index.json`` or tile (naming the file), or a window outside the map.
    """
    index = _read_tile_index(folder)
    full = (slice(0, index.spec.shape[0]), slice(0, index.spec.shape[1]))
    rows, cols = full if region_m is None else _region_window(index, region_m)
    shape = (rows.stop - rows.start, cols.stop - cols.start)
    arrays = {name: np.full(shape, index.fill[name], dtype=dtype) for name, dtype in index.dtypes.items()}
    for tile_x, tile_y, file in index.tiles:
        tile_rows, tile_cols = _tile_window(tile_x, tile_y, index.tile_cells, index.spec.shape)
        in_rows, in_cols = _overlap(rows, tile_rows), _overlap(cols, tile_cols)
        if in_rows.stop <= in_rows.start or in_cols.stop <= in_cols.start:
            continue
        tile = _read_tile(index, tile_x, tile_y, file)
        target = (slice(in_rows.start - rows.start, in_rows.stop - rows.start),
                  slice(in_cols.start - cols.start, in_cols.stop - cols.start))
        source = (slice(in_rows.start - tile_rows.start, in_rows.stop - tile_rows.start),
                  slice(in_cols.start - tile_cols.start, in_cols.stop - tile_cols.start))
        for name, values in tile.items():
            arrays[name][target] = values[source]
    spec = index.spec if (rows, cols) == full else _window_spec(index.spec, rows, cols)
    return OccupancyMap(spec, arrays.pop("mean"), arrays.pop("variance"), arrays.pop("observations"),
                        index.variance_meaning, {name: arrays[f"layer_{name}"] for name in index.layers})


def _window_spec(spec: GridSpec, rows: slice, cols: slice) -> GridSpec:
    resolution, (x0, y0) = spec.resolution_m, spec.origin_m
    return GridSpec(resolution_m=resolution,
                    size_m=((cols.stop - cols.start) * resolution, (rows.stop - rows.start) * resolution),
                    origin_m=(x0 + cols.start * resolution, y0 + rows.start * resolution))


# --- nav2 maps: map.yaml + a trinary image -------------------------------------------------

_PGM_SPACE = rb"(?:\s|#[^\n]*\n)+"
_PGM_HEADER = re.compile(rb"P5" + _PGM_SPACE + rb"(\d+)" + _PGM_SPACE + rb"(\d+)" + _PGM_SPACE + rb"(\d+)\s")
#: nav2's cell values.
NAV2_OCCUPIED, NAV2_FREE, NAV2_UNKNOWN = 100, 0, -1


@dataclass(frozen=True)
class Nav2Map:
    """A nav2 map as map_server loads it (mode trinary).

    Attributes
    ----------
    spec : GridSpec
        Resolution and lower-left corner from the YAML; extent from the image.
    pixels : ndarray of int, shape (n_y, n_x)
        The image's grey values as stored (uint8 or uint16; for a colour image the sum of its
        channels, int64), image order (row 0 at the highest y).
    cells : ndarray of int8, shape (n_y, n_x)
        map_server's occupancy values, grid order (row 0 at the lowest y): 100 occupied,
        0 free, -1 unknown.
    yaml_path, image_path : Path
    negate : bool
    occupied_thresh, free_thresh : float
        From the YAML.
    """

    spec: GridSpec
    pixels: np.ndarray
    cells: np.ndarray
    yaml_path: Path
    image_path: Path
    negate: bool
    occupied_thresh: float
    free_thresh: float


def _read_pgm(path: Path) -> tuple[np.ndarray, int]:
    """A binary (P5) PGM's pixels, shape (height, width), and its maxval, read with numpy alone
    (no image library's pixel limit)."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(65536)
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc}") from exc
    match = _PGM_HEADER.match(head)
    if match is None:
        raise DataError(f"{path}: not a binary PGM image: expected a 'P5 <width> <height> <maxval>' header")
    width, height, maxval = (int(v) for v in match.groups())
    if not (width > 0 and height > 0 and 0 < maxval < 65536):
        raise DataError(f"{path}: PGM header gives {width} x {height} pixels of maxval {maxval}; expected "
                        "positive sizes and maxval below 65536")
    dtype = np.dtype(np.uint8 if maxval < 256 else ">u2")
    pixels = np.fromfile(path, dtype=dtype, count=width * height, offset=match.end())
    if pixels.size != width * height:
        raise DataError(f"{path}: holds {pixels.size} pixels, expected {width} x {height} = {width * height}")
    return pixels.reshape(height, width), maxval


def _read_grey_image(path: Path, yaml_path: Path) -> tuple[np.ndarray, int]:
    """An image's grey values and their maximum: a PGM by :func:`_read_pgm`, others by Pillow,
    as map_server takes them: a grey image's values; a colour one's sum of red, green and blue,
    and of its opacity too where it has one (map_server averages them, alpha included in
    trinary mode), against the sum's maximum."""
    if not path.is_file():
        raise DataError(f"{path}: no such file; {yaml_path} names it as its image")
    if path.suffix.lower() in (".pgm", ".pnm"):
        return _read_pgm(path)
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            if image.mode in ("1", "L"):
                return np.asarray(image.convert("L")), 255
            if image.mode.startswith("I;16"):
                return np.asarray(image).astype(np.int64), 65535
            has_alpha = image.mode in ("RGBA", "LA", "PA") or "transparency" in image.info
            channels = np.asarray(image.convert("RGBA" if has_alpha else "RGB"), dtype=np.int64)
            return channels.sum(axis=2), 255 * channels.shape[2]
    except Image.DecompressionBombError as exc:
        raise DataError(f"{path}: {exc}; a map this large reads as a PGM (the nav2 exporter's format), "
                        "which has no such limit") from None
    except (OSError, UnidentifiedImageError, ValueError) as exc:
        raise DataError(f"{path}: not a readable image: {exc}") from exc


def _nav2_yaml(path: Path) -> dict[str, Any]:
    try:
        meta = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise DataError(f"{path}: not a readable YAML file: {exc}") from exc
    if not isinstance(meta, dict):
        raise DataError(f"{path}: holds a {type(meta).__name__}; expected a nav2 map YAML (image, resolution, "
                        "origin, negate, occupied_thresh, free_thresh)")
    for key, ok, expected in (
        ("image", lambda v: isinstance(v, str) and v, "an image file name"),
        ("resolution", lambda v: _is_number(v) and v > 0, "a number > 0 (metres per pixel)"),
        ("origin", lambda v: isinstance(v, list) and len(v) == 3 and all(_is_number(x) for x in v), "[x, y, yaw]"),
        ("negate", lambda v: v in (0, 1), "0 or 1"),
        ("occupied_thresh", lambda v: _is_number(v) and 0 <= v <= 1, "a number in [0, 1]"),
        ("free_thresh", lambda v: _is_number(v) and 0 <= v <= 1, "a number in [0, 1]"),
    ):
        if not ok(meta.get(key)):
            raise _bad_field(path, key, meta.get(key), expected)
    if meta.get("mode", "trinary") != "trinary":
        raise DataError(f"{path}: mode {meta['mode']!r}; this reader reads trinary maps (as the nav2 exporter "
                        "writes them)")
    if meta["origin"][2] != 0:
        raise DataError(f"{path}: origin yaw {meta['origin'][2]}; radarmap grids are axis-aligned: expected 0")
    return meta


def nav2_cells(pixels: np.ndarray, maxval: int, *, negate: bool, occupied_thresh: float,
               free_thresh: float) -> np.ndarray:
    """map_server's trinary occupancy values of an image, by its rules.

    Parameters
    ----------
    pixels : ndarray of int, shape (n_y, n_x)
        Grey values in ``[0, maxval]``, image order (row 0 at the highest y) (for a colour
        image, the sum of its channels).
    maxval : int
        The image's white.
    negate : bool
    occupied_thresh, free_thresh : float
        A pixel of occupancy ``occ = 1 - value / maxval`` (``value / maxval`` when negated) is
        occupied if ``occ > occupied_thresh``, free if ``occ < free_thresh``, else unknown.

    Returns
    -------
    ndarray of int8, shape (n_y, n_x)
        100, 0 or -1, grid order (row 0 at the lowest y).
    """
    shade = np.arange(maxval + 1) / maxval
    occupancy = shade if negate else 1.0 - shade
    table = np.where(occupancy > occupied_thresh, NAV2_OCCUPIED,
                     np.where(occupancy < free_thresh, NAV2_FREE, NAV2_UNKNOWN)).astype(np.int8)
    return table[pixels[::-1]]


def read_nav2_map(yaml_path: str | Path) -> Nav2Map:
    """Read a nav2 map: its YAML and the (trinary) image it names.

    Parameters
    ----------
    yaml_path : str or Path
        The map's YAML; a relative ``image`` is found beside it, as map_server does.

    Returns
    -------
    Nav2Map

    Raises
    ------
    DataError
        A missing or garbled YAML (naming the key and what was expected), a mode other than
        trinary, a rotated origin, or a missing, garbled or truncated image (naming the file).
    """
    yaml_path = Path(yaml_path)
    meta = _nav2_yaml(yaml_path)
    image_path = yaml_path.parent / meta["image"]
    pixels, maxval = _read_grey_image(image_path, yaml_path)
    if int(pixels.max(initial=0)) > maxval:
        raise DataError(f"{image_path}: holds values up to {int(pixels.max())}, above its maxval {maxval}")
    resolution = float(meta["resolution"])
    n_y, n_x = pixels.shape
    spec = _file_spec(yaml_path, resolution_m=resolution, size_m=(n_x * resolution, n_y * resolution),
                      origin_m=(float(meta["origin"][0]), float(meta["origin"][1])))
    cells = nav2_cells(pixels, maxval, negate=bool(meta["negate"]), occupied_thresh=float(meta["occupied_thresh"]),
                       free_thresh=float(meta["free_thresh"]))
    return Nav2Map(spec, pixels, cells, yaml_path, image_path, bool(meta["negate"]),
                   float(meta["occupied_thresh"]), float(meta["free_thresh"]))


def _nav2_occupancy_map(nav2: Nav2Map) -> OccupancyMap:
    """A nav2 map as an OccupancyMap: mean 1 (occupied), 0 (free), 0.5 (unknown, unobserved)."""
    known = nav2.cells != NAV2_UNKNOWN
    mean = np.where(nav2.cells == NAV2_OCCUPIED, 1.0, np.where(known, 0.0, 0.5))
    return OccupancyMap(nav2.spec, mean, mean * (1.0 - mean), known.astype(np.int64),
                        "Bernoulli variance p(1-p) of a nav2 trinary map (0 where known)", {"nav2_cells": nav2.cells})


# --- PNG figures and their georeferencing text chunk ---------------------------------------

#: The PNG text chunk (tEXt) in which the png exporter records, as JSON, where the map lies in
#: the image; and the version of that record.
PNG_METADATA_KEY = "radarmap"
PNG_FORMAT_VERSION = 1


@dataclass(frozen=True)
class MapImage:
    """A PNG written by the png exporter, with what georeferences it.

    Attributes
    ----------
    image : ndarray of uint8, shape (height, width, 4)
        The whole figure, RGBA.
    data : ndarray of uint8, shape (m_y * upsample_factor, m_x * upsample_factor, 4)
        The map area of ``image`` (a view), row 0 at the highest y; ``m = ceil(n / k)`` with
        ``k = downsample_factor`` and ``n`` the map's cells per axis.
    layer : str
        ``mean`` or ``variance``.
    resolution_m : float
        The map's cell edge.
    pixel_size_m : float
        Ground edge of one pixel of ``data``: ``resolution_m * k / upsample_factor``.
    origin_m : tuple of float
        Map-frame ``(x, y)`` of the lower-left corner of ``data`` (the map's origin).
    downsample_factor : int
        ``k``: a pixel of the overview stands for ``k x k`` cells (1: full resolution).
    upsample_factor : int
        Image pixels per overview pixel and axis (above 1 only for small maps, drawn enlarged).
    map_shape : tuple of int
        The map's ``(n_y, n_x)``.
    metadata : dict
        The whole record of the text chunk (also the reduction used and the pixel box).
    """

    image: np.ndarray
    data: np.ndarray
    layer: str
    resolution_m: float
    pixel_size_m: float
    origin_m: tuple[float, float]
    downsample_factor: int
    upsample_factor: int
    map_shape: tuple[int, int]
    metadata: dict[str, Any]


def _png_record(path: Path) -> tuple[np.ndarray, dict[str, Any]]:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            if image.format != "PNG":
                raise DataError(f"{path}: is a {image.format} image; expected a PNG written by the png exporter")
            text, pixels = dict(getattr(image, "text", {})), np.asarray(image.convert("RGBA"))
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (OSError, UnidentifiedImageError, ValueError) as exc:
        raise DataError(f"{path}: not a readable PNG: {exc}") from exc
    if PNG_METADATA_KEY not in text:
        raise DataError(f"{path}: has no {PNG_METADATA_KEY!r} text chunk; expected a PNG written by the png exporter")
    try:
        record = json.loads(text[PNG_METADATA_KEY])
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: the {PNG_METADATA_KEY!r} text chunk is not JSON: {exc}") from exc
    if not isinstance(record, dict) or record.get("format_version") != PNG_FORMAT_VERSION:
        version = record.get("format_version") if isinstance(record, dict) else record
        raise DataError(f"{path}: {PNG_METADATA_KEY!r} record of format_version {version!r}; this radarmap reads "
                        f"format_version {PNG_FORMAT_VERSION}")
    return pixels, record


def read_map_png(path: str | Path) -> MapImage:
    """Read a PNG of the png exporter and the record that georeferences it.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    MapImage
        The image, its map area, and the resolution per pixel, origin and downsample factor.

    Raises
    ------
    DataError
        A missing or unreadable file, a PNG without radarmap's text chunk, a record lacking a
        field, or a map area whose size is not the one the record implies.
    """
    path = Path(path)
    pixels, record = _png_record(path)
    try:
        left, top, width, height = (int(v) for v in record["data_box_px"])
        k, u = int(record["downsample_factor"]), int(record["upsample_factor"])
        n_y, n_x = (int(v) for v in record["map_shape"])
        resolution, origin = float(record["resolution_m"]), tuple(float(v) for v in record["origin_m"])
        layer = str(record["layer"])
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{path}: the {PNG_METADATA_KEY!r} record lacks or garbles {exc}; expected data_box_px, "
                        "downsample_factor, upsample_factor, map_shape, resolution_m, origin_m, layer") from exc
    expected = (-(-n_y // k) * u, -(-n_x // k) * u)
    inside = 0 <= left and 0 <= top and left + width <= pixels.shape[1] and top + height <= pixels.shape[0]
    if (height, width) != expected or not inside or len(origin) != 2:
        raise DataError(f"{path}: map area of {width} x {height} pixels at ({left}, {top}) in a {pixels.shape[1]} x "
                        f"{pixels.shape[0]} image; expected {expected[1]} x {expected[0]} for {n_x} x {n_y} cells "
                        f"at {k} cells per pixel, enlarged {u} times, inside the image")
    return MapImage(pixels, pixels[top:top + height, left:left + width], layer, resolution, resolution * k / u,
                    (origin[0], origin[1]), k, u, (n_y, n_x), record)


# --- any map -------------------------------------------------------------------------------

def read_map(path: str | Path) -> OccupancyMap:
    """Read a map from any of the files it is exported as, choosing by what ``path`` is.

    Parameters
    ----------
    path : str or Path
        A ``.npz`` (:func:`read_map_npz`), a map tile folder or its ``index.json``
        (:func:`read_map_tiles`), or a nav2 map's ``.yaml`` (:func:`read_nav2_map`).

    Returns
    -------
    OccupancyMap
        A nav2 map has mean 1 (occupied), 0 (free) or 0.5 (unknown), variance ``mean (1 -
        mean)``, observations 1 where known and 0 where unknown, and the nav2 values (100, 0,
        -1) as the layer ``nav2_cells``.

    Raises
    ------
    DataError
        A path that is none of these, or what the reader of its kind raises.
    """
    path = Path(path)
    if path.is_dir() or path.name == TILES_INDEX:
        return read_map_tiles(path if path.is_dir() else path.parent)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return read_map_npz(path)
    if suffix in (".yaml", ".yml"):
        return _nav2_occupancy_map(read_nav2_map(path))
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    raise DataError(f"{path}: expected a map .npz, a map tile folder (with {TILES_INDEX}) or a nav2 map .yaml")
