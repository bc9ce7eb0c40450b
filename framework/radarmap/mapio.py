"""Map and ground-truth files (``.npz``), and resampling ground truth onto a map's grid."""

from __future__ import annotations

import zipfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from .errors import DataError
from .files import atomic_write
from .types import GridSpec, GroundTruth, OccupancyMap


def _spec_from(arrays: dict[str, np.ndarray], shape: tuple[int, int], path: Path) -> GridSpec:
    try:
        resolution = float(np.asarray(arrays["resolution_m"]))
        origin = tuple(float(v) for v in np.asarray(arrays["origin_m"], dtype=float).ravel())
    except (TypeError, ValueError) as exc:
        raise DataError(f"{path}: resolution_m or origin_m is not numeric: {exc}") from exc
    if len(origin) != 2 or not resolution > 0:
        raise DataError(f"{path}: expected resolution_m > 0 and origin_m = (x, y), got {resolution}, {origin}")
    return GridSpec(resolution_m=resolution, size_m=(shape[1] * resolution, shape[0] * resolution), origin_m=origin)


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
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise DataError(f"{path}: not a readable .npz file: {exc}") from exc
    missing = [name for name in required if name not in arrays]
    if missing:
        raise DataError(f"{path}: lacks array(s) {', '.join(missing)}; expected {', '.join(required)}")
    return arrays


def _write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    def write(tmp: str) -> None:
        with open(tmp, "wb") as handle:
            np.savez_compressed(handle, **arrays)

    return atomic_write(path, write)


def write_map_npz(path: str | Path, occupancy_map: OccupancyMap) -> Path:
    """Write ``mean``, ``variance``, ``observations``, ``resolution_m``, ``origin_m``, the
    ``variance_meaning`` and every extra layer (as ``layer_<name>``)."""
    arrays = {
        "mean": occupancy_map.mean.astype(np.float64),
        "variance": occupancy_map.variance.astype(np.float64),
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
    mean = arrays["mean"].astype(float)
    if mean.ndim != 2:
        raise DataError(f"{path}: mean has shape {mean.shape}, expected a 2-D grid")
    spec = _spec_from(arrays, mean.shape, path)
    layers = {name[len("layer_"):]: value for name, value in arrays.items() if name.startswith("layer_")}
    try:
        return OccupancyMap(spec, mean, arrays["variance"].astype(float), arrays["observations"].astype(int),
                            str(arrays.get("variance_meaning", "unknown")), layers)
    except ValueError as exc:
        raise DataError(f"{path}: {exc}") from exc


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
