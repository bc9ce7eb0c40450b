"""The ``npz`` exporter: the whole map, losslessly, for analysis and ``radarmap evaluate``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from radarmap import BuildContext, OccupancyMap, check_file_name
from radarmap.mapio import write_map_npz


class NpzExporter:
    """Write ``map.npz``: ``mean``, ``variance``, ``observations``, ``resolution_m``, ``origin_m``,
    ``variance_meaning`` and the filter's extra layers as ``layer_<name>``."""

    name: ClassVar[str] = "npz"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        filename : str
        """

        filename: str = "map.npz"

        def __post_init__(self) -> None:
            check_file_name("filename", self.filename)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params

    def output_names(self) -> list[str]:
        return [self.params.filename]

    def export(self, occupancy_map: OccupancyMap, directory: Path) -> list[Path]:
        return [write_map_npz(directory / self.params.filename, occupancy_map)]
