"""The map's storage: square blocks of cells, allocated when a scan first touches them.

Cells lie on one lattice in the map frame: cell ``(ix, iy)`` spans ``[a + ix res, a + (ix + 1) res)``
on each axis, with the anchor ``a`` at the map origin for a growing grid and at the sub-cell
offset of ``origin_m`` for a bounded one, which is the range ``[k, k + n)`` of that lattice. Both
therefore put every bin into the same cell, and a growing map equals the bounded map of its
extent cell for cell.

A :class:`BlockStore` addresses cells by one flat index into its pool of blocks, ``slot x
cells_per_block + row x block_cells + column``, so that a filter keeps its state as arrays over
the pool (:meth:`BlockStore.layers`) and updates them by flat index. A growing grid's blocks are
``block_cells`` square, keyed by integer block coordinates (voxblox's block hash, in 2-D: here a
sorted key array searched by numpy); a bounded grid is a single block holding the whole
rectangle, allocated at the start, whose flat index is the row-major index of a dense grid.

The pool's arrays (:class:`PoolArray`) sit in address space reserved up front, so that growing
extends them in place: no value is copied or moved, and only the blocks in use are resident.
Where the reservation is refused they grow by doubling, copying.
"""

from __future__ import annotations

import math
import mmap
import os
import platform
import resource
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import MemoryLimitError, ParameterError
from .grid_kernels import block_bounds, mark_blocks, pool_indices
from .params import check_range

#: The largest bounded grid a run holds whole: 25 M cells (5000 x 5000); larger maps grow in blocks.
MAX_BOUNDED_CELLS = 25_000_000
#: The largest grid held as one array (a map's export, ground truth): 1 G cells, 8 GB per layer.
MAX_DENSE_CELLS = 1_000_000_000
#: Linux's MAP_NORESERVE (Python's mmap module names it only from 3.13 on): reserve address
#: space without committing memory for it.
_NORESERVE = 0x4000 if platform.system() == "Linux" and platform.machine() in ("x86_64", "aarch64") else 0
_KEY_OFFSET = 1 << 31


@dataclass(frozen=True, slots=True)
class GridSpec:
    """A square-cell grid in the map frame: bounded (a rectangle), or growing with the drive.

    Attributes
    ----------
    resolution_m : float
        Cell edge length.
    size_m : tuple of float or None
        Extent ``(x, y)``; the grid has ``ceil(size / resolution)`` cells per axis. None: the
        map has no bound and grows in blocks as scans touch new ground (see
        :class:`radarmap.grid.BlockStore`); ``shape`` is then undefined.
    origin_m : tuple of float or None
        Map-frame ``(x, y)`` of the lower-left corner of cell ``[0, 0]`` of a bounded grid.
        ``None`` centres a bounded grid on the map origin (the first scan's sensor position).
        An unbounded grid's cells have a corner at the map origin.
    block_cells : int
        Edge of a block of a growing map, in cells.
    max_memory_gb : float or None
        The run stops, with a checkpoint, before the map would take the process's resident
        memory above this; None: 85 % of the machine's memory.
    """

    resolution_m: float = 0.25
    size_m: tuple[float, float] | None = None
    origin_m: tuple[float, float] | None = None
    block_cells: int = 64
    max_memory_gb: float | None = None

    def __post_init__(self) -> None:
        check_range("resolution_m", self.resolution_m, low=0.0, low_open=True)
        check_range("block_cells", self.block_cells, low=4, high=1024)
        if self.max_memory_gb is not None:
            check_range("max_memory_gb", self.max_memory_gb, low=0.0, low_open=True)
        for name in ("resolution_m", "max_memory_gb"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ParameterError(name, f"must be finite, got {value!r}")
        if self.size_m is None:
            if self.origin_m is not None:
                raise ParameterError("origin_m", "places a bounded grid: give size_m with it, or neither "
                                                 "(a map that grows with the drive)")
            return
        if len(self.size_m) != 2:
            raise ParameterError("size_m", f"must have two entries (x, y), got {self.size_m!r}")
        for axis, size in zip("xy", self.size_m):
            if not (size > 0 and math.isfinite(size)):
                raise ParameterError("size_m", f"must be positive and finite, got {size!r} for {axis}")
        if self.origin_m is None:
            object.__setattr__(self, "origin_m", (-self.size_m[0] / 2.0, -self.size_m[1] / 2.0))
        elif len(self.origin_m) != 2 or not all(math.isfinite(v) for v in self.origin_m):
            raise ParameterError("origin_m", f"must be two finite numbers (x, y), got {self.origin_m!r}")
        object.__setattr__(self, "size_m", tuple(float(v) for v in self.size_m))
        object.__setattr__(self, "origin_m", tuple(float(v) for v in self.origin_m))
        cells = [size / self.resolution_m for size in self.size_m]
        if not all(math.isfinite(n) for n in cells):        # before shape takes their ceiling
            raise ParameterError("size_m", f"a grid of {cells[0]:.3g} x {cells[1]:.3g} cells is too large to "
                                           "hold as one array")
        if self.shape[0] * self.shape[1] > MAX_DENSE_CELLS:
            raise ParameterError("size_m", f"a grid of {self.shape[1]} x {self.shape[0]} cells is too large to "
                                           "hold as one array")

    @property
    def bounded(self) -> bool:
        """Whether the grid is a fixed rectangle (``size_m`` given)."""
        return self.size_m is not None

    def _require_bounds(self, what: str) -> None:
        if self.size_m is None:
            raise ValueError(f"GridSpec.{what}: a growing grid has no fixed extent; ask the map (its spec) instead")

    @property
    def shape(self) -> tuple[int, int]:
        """Cells per axis as ``(n_y, n_x)`` (a bounded grid only)."""
        self._require_bounds("shape")
        n_x = max(1, math.ceil(self.size_m[0] / self.resolution_m - 1e-9))
        n_y = max(1, math.ceil(self.size_m[1] / self.resolution_m - 1e-9))
        return n_y, n_x

    @property
    def n_cells(self) -> int:
        """Cells of a bounded grid."""
        self._require_bounds("n_cells")
        return self.shape[0] * self.shape[1]

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame coordinates of the cell centres: ``x`` shape (n_x,), ``y`` shape (n_y,)."""
        self._require_bounds("cell_centres")
        n_y, n_x = self.shape
        x = self.origin_m[0] + (np.arange(n_x) + 0.5) * self.resolution_m
        y = self.origin_m[1] + (np.arange(n_y) + 0.5) * self.resolution_m
        return x, y

    def extent_m(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the grid, for plotting."""
        self._require_bounds("extent_m")
        n_y, n_x = self.shape
        x0, y0 = self.origin_m
        return x0, x0 + n_x * self.resolution_m, y0, y0 + n_y * self.resolution_m



def machine_memory_bytes() -> int:
    """Physical memory of the machine, bytes."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def resident_bytes() -> int:
    """The process's resident memory now, bytes (Linux; elsewhere its peak so far)."""
    try:
        with open("/proc/self/statm", "rb") as handle:
            return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return peak_resident_bytes()


def peak_resident_bytes() -> int:
    """The process's peak resident memory so far, bytes."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak if platform.system() == "Darwin" else peak * 1024


class PoolArray:
    """Rows of one dtype over a pool, growing in place within address space reserved for them.

    Parameters
    ----------
    dtype : numpy dtype
    row_shape : tuple of int
        Shape of one row: ``()`` for one value per cell, ``(n,)`` for n per row.
    fill : scalar
        Value of rows as they are added.
    reserve_bytes : int
        Address space to reserve; rows beyond it are held by doubling and copying.

    Attributes
    ----------
    values : ndarray, shape (n, *row_shape)
        The rows in use (a view: take it again after :meth:`resize`).
    """

    def __init__(self, dtype: Any, row_shape: tuple[int, ...] = (), fill: Any = 0, *, reserve_bytes: int) -> None:
        self.dtype = np.dtype(dtype)
        self.row_shape = tuple(int(n) for n in row_shape)
        self.fill = fill
        self.row_bytes = self.dtype.itemsize * math.prod(self.row_shape)
        self._base = self._reserve(max(reserve_bytes // self.row_bytes, 1))
        self.values = self._base[:0]

    def _reserve(self, rows: int) -> np.ndarray:
        try:
            flags = mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | _NORESERVE
            region = mmap.mmap(-1, rows * self.row_bytes, flags=flags, prot=mmap.PROT_READ | mmap.PROT_WRITE)
        except (AttributeError, OSError, ValueError, OverflowError):     # no POSIX mmap, or refused
            return np.empty((1024, *self.row_shape), dtype=self.dtype)
        return np.frombuffer(region, dtype=self.dtype).reshape(rows, *self.row_shape)

    def __reduce__(self) -> tuple:
        # the rows in use, not the reservation behind them
        return _pool_array, (self.dtype.str, self.row_shape, self.fill, self.values.copy())

    @property
    def n(self) -> int:
        """Rows in use."""
        return self.values.shape[0]

    @property
    def nbytes(self) -> int:
        """Bytes of the rows in use."""
        return self.n * self.row_bytes

    def resize(self, n: int) -> np.ndarray:
        """Use ``n`` rows (new rows at ``fill``); returns :attr:`values`."""
        old = self.n
        if n > self._base.shape[0]:
            grown = np.empty((max(n, 2 * self._base.shape[0]), *self.row_shape), dtype=self.dtype)
            grown[:old] = self.values
            self._base = grown
        self.values = self._base[:n]
        if n > old:
            self.values[old:] = self.fill
        return self.values


def _pool_array(dtype: str, row_shape: tuple[int, ...], fill: Any, values: np.ndarray) -> PoolArray:
    array = PoolArray(dtype, row_shape, fill, reserve_bytes=max(values.nbytes, 1))
    array.resize(values.shape[0])[:] = values
    return array


class Layers:
    """Per-cell arrays over a store's pool, by name: ``layers.log_odds`` is the current array.

    Made by :meth:`BlockStore.layers`; the store grows them as it allocates blocks.
    """

    def __init__(self, arrays: dict[str, PoolArray]) -> None:
        object.__setattr__(self, "_arrays", arrays)

    def __getattr__(self, name: str) -> np.ndarray:
        arrays = self.__dict__.get("_arrays")                  # absent while copy or pickle builds one
        if arrays is None or name not in arrays:
            raise AttributeError(name)
        return arrays[name].values

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"layer {name!r}: assign into the array (layers.{name}[cells] = ...)")


class BlockStore:
    """The cells of a map in blocks, allocated as scans first touch them.

    Parameters
    ----------
    spec : GridSpec
        The grid: bounded (one block, the whole rectangle, allocated now) or growing.

    Raises
    ------
    ParameterError
        A bounded grid too large to hold whole.
    """

    def __init__(self, spec: GridSpec) -> None:
        self.spec = spec
        res = spec.resolution_m
        total = machine_memory_bytes()
        gb = spec.max_memory_gb
        self.limit_bytes = int(0.85 * total) if gb is None else int(gb * 2**30)
        self._reserve = min(self.limit_bytes, total)
        self._arrays: dict[str, PoolArray] = {}
        self._per_cell: dict[str, PoolArray] = {}
        if spec.bounded:
            n_y, n_x = spec.shape
            if n_x * n_y > MAX_BOUNDED_CELLS:
                raise ParameterError("size_m", f"a bounded grid of {n_x} x {n_y} cells is too large to hold "
                                               "whole; leave size_m and origin_m out to map in blocks")
            k = [math.floor(o / res + 1e-9) for o in spec.origin_m]
            anchor = [o - kk * res for o, kk in zip(spec.origin_m, k)]
            self.anchor_m = tuple(0.0 if abs(a) < 1e-9 * res else a for a in anchor)
            self.bounds = (k[0], k[1], k[0] + n_x, k[1] + n_y)       # cells [x0, y0, x1, y1)
            self.block_shape = (n_y, n_x)
        else:
            self.anchor_m = (0.0, 0.0)
            self.bounds = None
            self.block_shape = (spec.block_cells, spec.block_cells)
        self.cells_per_block = self.block_shape[0] * self.block_shape[1]
        # per slot, the block's integer coordinates; sorted keys and their slots find a block
        self._blocks = PoolArray(np.int64, (2,), 0, reserve_bytes=min(self._reserve, 2**30))
        self._keys = np.empty(0, dtype=np.int64)
        self._key_slots = np.empty(0, dtype=np.int64)
        if spec.bounded:
            self._add_blocks(np.zeros((1, 2), dtype=np.int64))

    # --- layout -----------------------------------------------------------------------------

    @property
    def n_blocks(self) -> int:
        """Blocks allocated."""
        return self._blocks.n

    @property
    def n_cells(self) -> int:
        """Cells of the pool in use (blocks x cells per block)."""
        return self.n_blocks * self.cells_per_block

    @property
    def block_coordinates(self) -> np.ndarray:
        """Integer coordinates ``(bx, by)`` of each slot's block, shape (n_blocks, 2)."""
        return self._blocks.values

    def block_window(self, x0: int, y0: int, x1: int, y1: int) -> tuple[int, int, int, int]:
        """The lattice cells ``[x0, x1) x [y0, y1)`` clipped to the bounds (a growing grid has none)."""
        if self.bounds is None:
            return x0, y0, x1, y1
        bx0, by0, bx1, by1 = self.bounds
        return max(x0, bx0), max(y0, by0), min(x1, bx1), min(y1, by1)

    def locate(self, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        """Flat pool indices of lattice cells, allocating the blocks not yet in the pool.

        Parameters
        ----------
        ix, iy : ndarray of int, shape (n,)
            Lattice cells; inside the bounds of a bounded grid.

        Returns
        -------
        ndarray of intp, shape (n,)

        Raises
        ------
        MemoryLimitError
            If the new blocks would take the process above ``max_memory_gb`` (nothing is
            allocated then).
        """
        ix, iy = np.asarray(ix, dtype=np.int64), np.asarray(iy, dtype=np.int64)
        if self.bounds is not None:
            return ((iy - self.bounds[1]) * self.block_shape[1] + (ix - self.bounds[0])).astype(np.intp)
        b = self.block_shape[0]
        if ix.size == 0:
            return np.empty(0, dtype=np.intp)
        shift = b.bit_length() - 1 if b & (b - 1) == 0 else -1
        bx0, by0, bx1, by1 = block_bounds(ix, iy, b, shift)
        n_bx, n_by = bx1 - bx0 + 1, by1 - by0 + 1
        if n_bx * n_by > 4 * ix.size + 65536:          # cells far apart: the distinct blocks instead
            bx, ox = np.divmod(ix, b)
            by, oy = np.divmod(iy, b)
            keys, inverse = np.unique(self._key(bx, by), return_inverse=True)
            ubx, uby = keys % (1 << 32) - _KEY_OFFSET, keys // (1 << 32)
            slots = self._find(ubx, uby)
            new = np.flatnonzero(slots < 0)
            if new.size:
                slots[new] = self._add_blocks(np.column_stack([ubx[new], uby[new]]))
            return (slots[inverse.ravel()] * self.cells_per_block + oy * b + ox).astype(np.intp)
        # a table over the blocks the query spans (a scan spans a few hundred), then a gather;
        # new blocks are allocated in key order (by row, then column) either way
        touched = np.zeros(n_bx * n_by, dtype=bool)
        mark_blocks(ix, iy, b, shift, bx0, by0, n_bx, touched)
        spanned = np.flatnonzero(touched)
        table = np.full(n_bx * n_by, -1, dtype=np.int64)
        table[spanned] = self._find(spanned % n_bx + bx0, spanned // n_bx + by0)
        new = spanned[table[spanned] < 0]
        if new.size:
            table[new] = self._add_blocks(np.column_stack([new % n_bx + bx0, new // n_bx + by0]))
        out = np.empty(ix.size, dtype=np.intp)
        pool_indices(ix, iy, b, shift, bx0, by0, n_bx, table, self.cells_per_block, out)
        return out

    @staticmethod
    def _key(bx: np.ndarray, by: np.ndarray) -> np.ndarray:
        # by row, then column: block coordinates within +-2^31 fill a signed 64-bit key
        return by * (1 << 32) + (bx + _KEY_OFFSET)

    def _find(self, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
        """Slots of blocks, -1 where not allocated."""
        keys = self._key(bx, by)
        slots = np.full(keys.size, -1, dtype=np.int64)
        if self._keys.size:
            at = np.minimum(np.searchsorted(self._keys, keys), self._keys.size - 1)
            hit = self._keys[at] == keys
            slots[hit] = self._key_slots[at[hit]]
        return slots

    def _add_blocks(self, coords: np.ndarray) -> np.ndarray:
        """Allocate blocks at ``coords`` (shape (k, 2), new), in the given order; their slots."""
        k = coords.shape[0]
        self.check_memory(k * self.cells_per_block * self.bytes_per_cell(), f"{k} new blocks of the map")
        first = self.n_blocks
        self._blocks.resize(first + k)[first:] = coords
        slots = np.arange(first, first + k, dtype=np.int64)
        keys = self._key(coords[:, 0], coords[:, 1])
        order = np.argsort(np.concatenate([self._keys, keys]), kind="stable")
        self._keys = np.concatenate([self._keys, keys])[order]
        self._key_slots = np.concatenate([self._key_slots, slots])[order]
        for array in self._per_cell.values():
            array.resize(self.n_cells)
        return slots

    def lattice_cells(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The lattice cells ``(ix, iy)`` of flat pool indices, each shape (n,)."""
        slot, offset = np.divmod(np.asarray(cells, dtype=np.int64), self.cells_per_block)
        oy, ox = np.divmod(offset, self.block_shape[1])
        origin = self._block_origins()[slot]
        return origin[:, 0] + ox, origin[:, 1] + oy

    def _block_origins(self) -> np.ndarray:
        if self.bounds is not None:
            return np.array([self.bounds[:2]], dtype=np.int64)
        return self.block_coordinates * self.block_shape[0]

    # --- the map's extent ----------------------------------------------------------------------

    def map_spec(self) -> GridSpec:
        """The bounded grid the map is exported on: the grid itself, or the bounding box of the
        allocated blocks (one block at the origin before any is)."""
        if self.bounds is not None:
            return GridSpec(resolution_m=self.spec.resolution_m, size_m=self.spec.size_m, origin_m=self.spec.origin_m)
        b, res = self.block_shape[0], self.spec.resolution_m
        coords = self.block_coordinates if self.n_blocks else np.zeros((1, 2), dtype=np.int64)
        lo, hi = coords.min(axis=0), coords.max(axis=0) + 1
        cells = int(np.prod((hi - lo) * b))
        if cells > MAX_DENSE_CELLS:
            raise MemoryLimitError(f"grid: the map's bounding box of {cells} cells is more than the {MAX_DENSE_CELLS} "
                                   "radarmap lays out as one array")
        size = tuple(float((h - low) * b * res) for low, h in zip(lo, hi))
        origin = tuple(float(low * b * res) + a for low, a in zip(lo, self.anchor_m))
        return GridSpec(resolution_m=res, size_m=size, origin_m=origin)

    def dense(self, values: np.ndarray, fill: Any) -> np.ndarray:
        """Per-cell pool values laid out on :meth:`map_spec`, ``fill`` where no block is.

        Parameters
        ----------
        values : ndarray, shape (n_cells,)
            One value per pool cell.
        fill : scalar

        Returns
        -------
        ndarray, shape (n_y, n_x) of :meth:`map_spec`
        """
        values = np.asarray(values)
        if values.shape != (self.n_cells,):
            raise ValueError(f"BlockStore.dense: expected {self.n_cells} values (one per pool cell), "
                             f"got shape {values.shape}")
        n_y, n_x = self.map_spec().shape
        self.check_memory(n_y * n_x * values.itemsize, "the map laid out on its bounding box")
        if self.bounds is not None:
            return values.reshape(self.block_shape).copy()
        b = self.block_shape[0]
        out = np.full((n_y // b, b, n_x // b, b), fill, dtype=values.dtype)
        if self.n_blocks:
            rel = self.block_coordinates - self.block_coordinates.min(axis=0)
            out[rel[:, 1], :, rel[:, 0], :] = values.reshape(self.n_blocks, b, b)
        return out.reshape(n_y, n_x)

    def dense_of(self, values_of: Callable[[np.ndarray], tuple[np.ndarray, ...]], fills: tuple[Any, ...],
                 *, chunk_cells: int = 65536) -> tuple[np.ndarray, ...]:
        """Layers computed from the pool a few blocks at a time, laid out on :meth:`map_spec`.

        Parameters
        ----------
        values_of : callable
            ``values_of(cells)`` gives, for flat pool indices (shape (n,)), one array of shape
            (n,) per layer.
        fills : tuple
            Each layer's value where no block is; also its dtype's source.
        chunk_cells : int
            Cells per call, which bounds the temporaries ``values_of`` makes.

        Returns
        -------
        tuple of ndarray, each shape (n_y, n_x) of :meth:`map_spec`
        """
        n_y, n_x = self.map_spec().shape
        self.check_memory(n_y * n_x * sum(np.asarray(f).itemsize for f in fills), "the map laid out on its bounding box")
        outs = [np.full((n_y, n_x), fill) for fill in fills]
        if self.bounds is not None:                 # one block, laid out row-major already
            for first in range(0, self.n_cells, chunk_cells):
                cells = np.arange(first, min(first + chunk_cells, self.n_cells))
                for out, values in zip(outs, values_of(cells)):
                    out.reshape(-1)[cells] = values
            return tuple(outs)
        b = self.block_shape[0]
        per_chunk = max(chunk_cells // self.cells_per_block, 1)
        origin = self.block_coordinates.min(axis=0) if self.n_blocks else np.zeros(2, dtype=np.int64)
        for first in range(0, self.n_blocks, per_chunk):
            last = min(first + per_chunk, self.n_blocks)
            rel = self.block_coordinates[first:last] - origin
            layers = values_of(np.arange(first * self.cells_per_block, last * self.cells_per_block))
            for out, values in zip(outs, layers):
                out.reshape(n_y // b, b, n_x // b, b)[rel[:, 1], :, rel[:, 0], :] = values.reshape(-1, b, b)
        return tuple(outs)

    # --- state over the pool -----------------------------------------------------------------

    def layers(self, namespace: str, **fields: tuple[Any, Any]) -> Layers:
        """Per-cell arrays over the pool, grown (at their fill value) as blocks are allocated.

        Parameters
        ----------
        namespace : str
            Names the arrays in checkpoints (``namespace.field``): a filter's name.
        **fields : (dtype, fill)

        Returns
        -------
        Layers
        """
        arrays = {}
        for name, (dtype, fill) in fields.items():
            # a bounded grid's one block is allocated already: its layers come whole, now
            self.check_memory(self.n_cells * np.dtype(dtype).itemsize, f"{namespace}.{name} over {self.n_cells} cells")
            array = self._register(f"{namespace}.{name}", PoolArray(dtype, (), fill, reserve_bytes=self._reserve))
            array.resize(self.n_cells)
            self._per_cell[f"{namespace}.{name}"] = array
            arrays[name] = array
        return Layers(arrays)

    def rows(self, name: str, dtype: Any, row_shape: tuple[int, ...], fill: Any = 0) -> PoolArray:
        """Further state of the map that is not one value per pool cell (a particle filter's
        particles, a row per observed cell): grown by its owner, counted, checkpointed."""
        return self._register(name, PoolArray(dtype, row_shape, fill, reserve_bytes=self._reserve))

    def _register(self, name: str, array: PoolArray) -> PoolArray:
        if name in self._arrays:
            raise ValueError(f"BlockStore: state {name!r} is registered already (one filter per map)")
        self._arrays[name] = array
        return array

    def bytes_per_cell(self) -> int:
        """Bytes of per-cell state in each pool cell."""
        return sum(a.row_bytes for a in self._per_cell.values())

    def state_bytes(self) -> int:
        """Bytes of the map's state in use: the per-cell layers, further rows and the block index."""
        return sum(a.nbytes for a in self._arrays.values()) + self._blocks.nbytes + 2 * self._keys.nbytes

    def check_memory(self, extra_bytes: int, what: str) -> None:
        """Refuse to grow the map by ``extra_bytes`` if that takes the process above the limit.

        Raises
        ------
        MemoryLimitError
        """
        if extra_bytes <= 0:
            return
        now = resident_bytes()
        if now + extra_bytes > self.limit_bytes:
            raise MemoryLimitError(
                f"grid.max_memory_gb: {what} ({extra_bytes / 2**20:.0f} MiB) would take the process from "
                f"{now / 2**30:.2f} GiB to above the limit of {self.limit_bytes / 2**30:.2f} GiB; the map holds "
                f"{self.n_blocks} blocks ({self.state_bytes() / 2**30:.2f} GiB of state)")

    def report(self) -> dict[str, Any]:
        """What run.json says of the map's storage."""
        return {"bounded": self.spec.bounded, "block_shape": list(self.block_shape), "blocks": self.n_blocks,
                "cells_allocated": self.n_cells, "state_bytes": self.state_bytes(),
                "limit_bytes": self.limit_bytes}

    def checkpoint_state(self) -> dict[str, np.ndarray]:
        """The blocks and every registered state array (the pool and its index)."""
        state = {"blocks": self.block_coordinates.copy()}
        state.update({f"state/{name}": array.values for name, array in self._arrays.items()})
        return state

    def restore_state(self, state: dict[str, np.ndarray]) -> None:
        """Put a state from :meth:`checkpoint_state` back into a store built with the same spec
        and whose owners have registered the same arrays."""
        blocks = np.asarray(state["blocks"], dtype=np.int64).reshape(-1, 2)
        names = {key.partition("/")[2] for key in state if key.startswith("state/")}
        if names != set(self._arrays):
            raise ValueError(f"the checkpoint's map state holds {sorted(names)}, the map {sorted(self._arrays)}")
        self.check_memory(sum(np.asarray(v).nbytes for k, v in state.items() if k.startswith("state/")),
                          "restoring the checkpoint's map")
        if self.bounds is None:
            self._blocks.resize(0)
            self._keys = np.empty(0, dtype=np.int64)
            self._key_slots = np.empty(0, dtype=np.int64)
            if blocks.size:
                self._add_blocks(blocks)
        for name, array in self._arrays.items():
            values = np.asarray(state[f"state/{name}"])
            array.resize(values.shape[0])[:] = values
