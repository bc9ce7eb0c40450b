"""The ``nav2`` exporter: a trinary PGM and its YAML, as ROS 2 nav2's map_server loads them."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import yaml
from PIL import Image

from radarmap import BuildContext, OccupancyMap, ParameterError, check_file_name, check_range
from radarmap.files import atomic_write

#: Trinary pixel values written by nav2's map_saver.
OCCUPIED_PIXEL, FREE_PIXEL, UNKNOWN_PIXEL = 0, 254, 205
#: Thresholds written into the YAML. map_server reads a pixel as free when 1 - value/255 is
#: below free_thresh; the unknown pixel 205 gives 0.19608, so free_thresh must stay below it
#: (map_saver's own default of 0.25 would load our unknown cells as free).
YAML_OCCUPIED_THRESH, YAML_FREE_THRESH = 0.65, 0.196


def trinary_pixels(mean: np.ndarray, observed: np.ndarray, occupied_p: float, free_p: float) -> np.ndarray:
    """Classify cells for a nav2 trinary image, in image order (row 0 = highest y).

    Parameters
    ----------
    mean : ndarray, shape (n_y, n_x)
        Occupancy probability, grid order (row 0 = lowest y).
    observed : ndarray of bool, shape (n_y, n_x)
    occupied_p, free_p : float
        A cell is occupied if ``mean > occupied_p``, free if ``mean < free_p``; else unknown.

    Returns
    -------
    ndarray of uint8, shape (n_y, n_x)
    """
    pixels = np.full(mean.shape, UNKNOWN_PIXEL, dtype=np.uint8)
    pixels[observed & (mean > occupied_p)] = OCCUPIED_PIXEL
    pixels[observed & (mean < free_p)] = FREE_PIXEL
    return pixels[::-1]


class Nav2Exporter:
    """Write ``map.pgm`` (8-bit binary PGM) and ``map.yaml`` for nav2's map_server (mode trinary).

    The image is the whole map (the bounding box of the touched blocks), one pixel per cell at
    any size: PGM has no pixel limit. Cells never observed are unknown. The YAML's ``origin`` is
    the map-frame pose of the lower-left pixel, as nav2 expects. Read back with
    :func:`radarmap.mapio.read_nav2_map`.
    """

    name: ClassVar[str] = "nav2"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        basename : str
            Writes ``<basename>.pgm`` and ``<basename>.yaml``.
        occupied_p, free_p : float
            Occupancy probability above which a cell is occupied, below which it is free
            (nav2's defaults 0.65 and 0.25).
        """

        basename: str = "map"
        occupied_p: float = 0.65
        free_p: float = 0.25

        def __post_init__(self) -> None:
            check_file_name("basename", self.basename)
            check_range("occupied_p", self.occupied_p, low=0.0, high=1.0)
            check_range("free_p", self.free_p, low=0.0, high=1.0)
            if self.free_p >= self.occupied_p:
                raise ParameterError("free_p", f"must be below occupied_p ({self.occupied_p}), got {self.free_p}")

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params

    def output_names(self) -> list[str]:
        return [f"{self.params.basename}.pgm", f"{self.params.basename}.yaml"]

    def export(self, occupancy_map: OccupancyMap, directory: Path) -> list[Path]:
        p = self.params
        pixels = trinary_pixels(occupancy_map.mean, occupancy_map.observations > 0, p.occupied_p, p.free_p)
        image_path = directory / f"{p.basename}.pgm"
        atomic_write(image_path, lambda tmp: Image.fromarray(pixels, mode="L").save(tmp, format="PPM"))
        spec = occupancy_map.spec
        meta = {
            "image": image_path.name,
            "mode": "trinary",
            "resolution": float(spec.resolution_m),
            "origin": [float(spec.origin_m[0]), float(spec.origin_m[1]), 0.0],
            "negate": 0,
            "occupied_thresh": YAML_OCCUPIED_THRESH,
            "free_thresh": YAML_FREE_THRESH,
        }
        yaml_path = directory / f"{p.basename}.yaml"

        def write(tmp: str) -> None:
            with open(tmp, "w", encoding="utf-8") as handle:
                yaml.safe_dump(meta, handle, default_flow_style=None, sort_keys=False)

        atomic_write(yaml_path, write)
        return [image_path, yaml_path]
