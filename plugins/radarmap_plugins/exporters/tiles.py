"""The ``tiles`` exporter: the map as a folder of square tiles of cells, for maps too large to
read whole (a city's), read back tile by tile or a window at a time by :mod:`radarmap.mapio`.

Why ``.npz`` tiles and a JSON index, not a zarr store: a zarr store is the same idea (chunks
plus JSON metadata), but zarr would be a new dependency for every install, and its on-disk
format changed from v2 to v3 (zarr-python 3), so which zarr wrote a store decides who can read
it. The tile folder needs only numpy and the standard library, and is readable without
radarmap (``json.load`` the index, ``numpy.load`` a tile); the index keeps what zarr's
metadata would (grid, dtypes, fill values) and what it would not (the map's resolution, origin
and ``variance_meaning``); every tile file is written atomically and the folder is renamed into
place only when complete; and tiles without observations are simply absent, as zarr leaves
empty chunks unwritten.

Layout (``index.json`` states it too): tile ``(tile_x, tile_y)`` holds the map's rows
``tile_y * tile_cells`` onwards (row 0 at the lowest y) and columns ``tile_x * tile_cells``
onwards, cut at the map's edge, in ``tile_x0003_y0012.npz`` for tile (3, 12). The exported map
starts on a corner of the map's blocks, so with ``tile_cells`` a multiple of ``grid.block_cells``
(256 = 4 x 64 by default) every tile is a square of whole blocks, and the tiles not written are
those of blocks never allocated or never observed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from radarmap import BuildContext, OccupancyMap, check_file_name, check_range
from radarmap.mapio import NPZ_COMPRESSLEVEL, write_map_tiles


class TilesExporter:
    """Write ``map_tiles/``: ``index.json`` and one compressed ``.npz`` per tile holding an
    observed cell (``mean``, ``variance``, ``observations``, ``layer_<name>``, in the map's dtypes).

    A reader fills the tiles not written with the index's fill values (a never-observed cell's
    values: the filter's prior). Read back with :func:`radarmap.mapio.read_map_tiles` (the map,
    or a window in metres) or :func:`radarmap.mapio.iter_map_tiles` (tile by tile).
    """

    name: ClassVar[str] = "tiles"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        folder : str
            The folder written inside the output folder.
        tile_cells : int
            Edge of a tile, in cells (256 at 8 bytes a cell: 0.5 MB a layer before compression).
        compresslevel : int
            zlib level of the tile files, 0 (stored) to 9; 1 is fastest of the compressed ones.
        """

        folder: str = "map_tiles"
        tile_cells: int = 256
        compresslevel: int = NPZ_COMPRESSLEVEL

        def __post_init__(self) -> None:
            check_file_name("folder", self.folder)
            check_range("tile_cells", self.tile_cells, low=16, high=8192)
            check_range("compresslevel", self.compresslevel, low=0, high=9)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params

    def output_names(self) -> list[str]:
        return [self.params.folder]

    def export(self, occupancy_map: OccupancyMap, directory: Path) -> list[Path]:
        p = self.params
        return [write_map_tiles(directory / p.folder, occupancy_map, tile_cells=p.tile_cells,
                                compresslevel=p.compresslevel)]
