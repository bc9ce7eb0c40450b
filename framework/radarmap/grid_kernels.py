"""The compiled passes of :meth:`radarmap.grid.BlockStore.locate` over a query's cells.

Floor division by the block size ``b``: the same blocks and offsets as numpy's ``divmod``, for
negative cells too; an arithmetic shift by ``shift`` where ``b == 2**shift`` (``shift`` -1
otherwise).
"""

from __future__ import annotations

import numba


@numba.njit(cache=True, nogil=True, inline="always")
def _block(i, b, shift):
    return i >> shift if shift >= 0 else i // b


@numba.njit(cache=True, nogil=True)
def block_bounds(ix, iy, b, shift):
    """Smallest and largest block coordinates ``(bx0, by0, bx1, by1)`` of cells ``(ix, iy)``
    (non-empty)."""
    lo_x, lo_y, hi_x, hi_y = ix[0], iy[0], ix[0], iy[0]
    for i in range(ix.size):
        lo_x, hi_x = min(lo_x, ix[i]), max(hi_x, ix[i])
        lo_y, hi_y = min(lo_y, iy[i]), max(hi_y, iy[i])
    return _block(lo_x, b, shift), _block(lo_y, b, shift), _block(hi_x, b, shift), _block(hi_y, b, shift)


@numba.njit(cache=True, nogil=True)
def mark_blocks(ix, iy, b, shift, bx0, by0, n_bx, touched):
    """``touched[(by - by0) * n_bx + (bx - bx0)] = True`` for the block of every cell."""
    for i in range(ix.size):
        touched[(_block(iy[i], b, shift) - by0) * n_bx + (_block(ix[i], b, shift) - bx0)] = True


@numba.njit(cache=True, nogil=True)
def pool_indices(ix, iy, b, shift, bx0, by0, n_bx, table, cells_per_block, out):
    """``out[i] = table[block of cell i] * cells_per_block + offset of cell i in its block``."""
    for i in range(ix.size):
        bx, by = _block(ix[i], b, shift), _block(iy[i], b, shift)
        out[i] = table[(by - by0) * n_bx + (bx - bx0)] * cells_per_block + (iy[i] - by * b) * b + (ix[i] - bx * b)
