"""The ``png`` exporter: mean and variance images with axes in metres and a colour scale."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from radarmap import BuildContext, OccupancyMap, check_range
from radarmap.files import atomic_write


def map_figure(layer: np.ndarray, occupancy_map: OccupancyMap, *, title: str, label: str,
               cmap: str, vmin: float, vmax: float, max_pixels: int) -> Figure:
    """A figure of one grid layer; unobserved cells are drawn grey.

    Parameters
    ----------
    layer : ndarray, shape (n_y, n_x)
    occupancy_map : OccupancyMap
        Supplies the extent and which cells were observed.
    """
    n_y, n_x = layer.shape
    scale = min(1.0, max_pixels / max(n_x, n_y))
    width_in = max(4.0, n_x * scale / 100.0 + 1.6)
    height_in = max(3.0, n_y * scale / 100.0 + 0.9)
    figure = Figure(figsize=(width_in, height_in), dpi=100, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    shown = np.ma.masked_where(occupancy_map.observations == 0, layer)
    image = axes.imshow(shown, origin="lower", extent=occupancy_map.spec.extent_m(),
                        cmap=matplotlib.colormaps[cmap].with_extremes(bad="#b0b0b0"),
                        vmin=vmin, vmax=vmax, interpolation="nearest")
    axes.set_xlabel("x (m, map frame)")
    axes.set_ylabel("y (m)")
    axes.set_title(title, fontsize=10)
    figure.colorbar(image, ax=axes, label=label, shrink=0.9)
    return figure


class PngExporter:
    """Write ``map_mean.png`` (posterior mean occupancy) and ``map_variance.png``.

    Grey marks cells no scan observed.
    """

    name: ClassVar[str] = "png"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        prefix : str
            Writes ``<prefix>_mean.png`` and ``<prefix>_variance.png``.
        max_pixels : int
            Longest side of the map image, in pixels; larger grids are drawn downscaled.
        """

        prefix: str = "map"
        max_pixels: int = 1600

        def __post_init__(self) -> None:
            check_range("max_pixels", self.max_pixels, low=100, high=10000)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params

    def export(self, occupancy_map: OccupancyMap, directory: Path) -> list[Path]:
        p = self.params
        variance_max = float(np.max(occupancy_map.variance, initial=0.0)) or 1.0
        layers = [
            ("mean", occupancy_map.mean, "mean occupancy", "P(occupied)", "gray_r", 0.0, 1.0),
            ("variance", occupancy_map.variance, f"variance: {occupancy_map.variance_meaning}",
             "variance", "magma", 0.0, variance_max),
        ]
        written = []
        for suffix, layer, title, label, cmap, vmin, vmax in layers:
            figure = map_figure(layer, occupancy_map, title=title, label=label, cmap=cmap, vmin=vmin,
                                vmax=vmax, max_pixels=p.max_pixels)
            path = directory / f"{p.prefix}_{suffix}.png"
            written.append(atomic_write(path, lambda tmp, f=figure: f.savefig(tmp, format="png")))
        return written
