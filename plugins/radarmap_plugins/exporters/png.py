"""The ``png`` exporter: mean and variance images with axes in metres and a colour scale.

A map whose longest side exceeds ``max_pixels`` cells is drawn as an overview: its layers are
first reduced over blocks of ``k x k`` cells, ``k = ceil(longest side / max_pixels)``, and the
figure's title and the PNG's text chunk say so. The mean layer keeps, by default, the maximum
over a block's observed cells: a wall one cell thick then stays visible at any ``k``, where the
block's average would fade it into the free ground around it (a wall cell of 0.9 among free
cells of 0.1 averages 0.11 over an 8 x 8 block); OctoMap's inner nodes keep their children's
maximum occupancy for the same reason. ``mean_reduction: mean`` averages instead. The variance
is averaged over the observed cells. An overview pixel is observed if any of its cells is.

The map area is placed in the figure pixel for pixel (``Figure.figimage``), never resampled by
matplotlib, and its place in the image, the map's origin and the metres per pixel are recorded
as JSON in the PNG's ``radarmap`` text chunk, which :func:`radarmap.mapio.read_map_png` reads to
georeference the image.
"""

from __future__ import annotations

import json
import math
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar, Literal

import numpy as np

from radarmap import BuildContext, OccupancyMap, check_file_name, check_range
from radarmap.files import atomic_write
from radarmap.mapio import PNG_FORMAT_VERSION, PNG_METADATA_KEY

if TYPE_CHECKING:                     # matplotlib is imported when a map is drawn, not with the plugins
    from matplotlib.figure import Figure

#: Colour of cells (or overview pixels) no scan observed.
UNOBSERVED_COLOUR = "#b0b0b0"
#: Room around the map area, in pixels: axis labels (left, bottom), colour bar (right), and
#: above it per line of the title, which is wrapped to the figure's width.
MARGIN_LEFT_PX, MARGIN_RIGHT_PX, MARGIN_BOTTOM_PX, MARGIN_TOP_PX = 90, 130, 55, 20
TITLE_LINE_PX, TITLE_CHAR_PX = 15, 7
COLOUR_BAR_GAP_PX, COLOUR_BAR_WIDTH_PX = 20, 20
#: A small map is drawn enlarged, each cell a square of pixels, to about this many pixels.
MIN_MAP_AREA_PX = 400
DPI = 100


def downsample_factor(shape: tuple[int, int], max_pixels: int) -> int:
    """``k``: cells per overview pixel and axis, so that the longest side fits ``max_pixels``."""
    return max(1, math.ceil(max(shape) / max_pixels))


def reduce_layer(layer: np.ndarray, observed: np.ndarray, factor: int, *,
                 statistic: Literal["max", "mean"]) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a layer over ``factor x factor`` blocks of cells, counting observed cells only.

    The grid is padded with unobserved cells to a multiple of ``factor`` on each axis, so the
    last row and column of blocks may reach past the map's edge.

    Parameters
    ----------
    layer : ndarray of float, shape (n_y, n_x)
        Grid order (row 0 at the lowest y).
    observed : ndarray of bool, shape (n_y, n_x)
    factor : int
        ``k >= 1``.
    statistic : {"max", "mean"}
        Of the block's observed cells.

    Returns
    -------
    values : ndarray of float64, shape (ceil(n_y / k), ceil(n_x / k))
        NaN where no cell of the block is observed.
    seen : ndarray of bool, shape (ceil(n_y / k), ceil(n_x / k))
        Whether any cell of the block is observed.

    Notes
    -----
    Allocates one float64 copy of the padded layer and one bool mask of it.
    """
    n_y, n_x = layer.shape
    m_y, m_x = -(-n_y // factor), -(-n_x // factor)
    padded = np.full((m_y * factor, m_x * factor), -np.inf if statistic == "max" else 0.0)
    np.copyto(padded[:n_y, :n_x], layer, where=observed)
    seen_cells = np.zeros(padded.shape, dtype=bool)
    seen_cells[:n_y, :n_x] = observed
    counts = _block_reduce(seen_cells, factor, np.add, dtype=np.int64)
    if statistic == "max":
        values = _block_reduce(padded, factor, np.maximum)
    else:
        values = _block_reduce(padded, factor, np.add) / np.maximum(counts, 1)
    seen = counts > 0
    values[~seen] = np.nan
    return values, seen


def _block_reduce(array: np.ndarray, factor: int, ufunc: np.ufunc, **kwargs) -> np.ndarray:
    """``ufunc`` over ``factor x factor`` blocks of an array whose sides are multiples of ``factor``:
    first over each block's rows (whole contiguous rows at a time), then over its columns."""
    m_y, m_x = array.shape[0] // factor, array.shape[1] // factor
    rows = ufunc.reduce(array.reshape(m_y, factor, m_x * factor), axis=1, **kwargs)
    return ufunc.reduce(rows.reshape(m_y, m_x, factor), axis=2, **kwargs)


def layer_rgba(values: np.ndarray, seen: np.ndarray, *, cmap: str, vmin: float, vmax: float,
               upsample: int = 1) -> np.ndarray:
    """Colour a (reduced) layer, unobserved pixels grey, in image order.

    Parameters
    ----------
    values : ndarray of float, shape (m_y, m_x)
        Grid order (row 0 at the lowest y).
    seen : ndarray of bool, shape (m_y, m_x)
    cmap : str
        A matplotlib colormap's name.
    vmin, vmax : float
        The colour scale's range.
    upsample : int
        Each value becomes ``upsample x upsample`` pixels.

    Returns
    -------
    ndarray of uint8, shape (m_y * upsample, m_x * upsample, 4)
        RGBA, row 0 at the highest y.
    """
    import matplotlib
    from matplotlib.colors import Normalize

    colours = matplotlib.colormaps[cmap].with_extremes(bad=UNOBSERVED_COLOUR)
    rgba = colours(Normalize(vmin, vmax)(np.ma.masked_where(~seen, values)), bytes=True)[::-1]
    if upsample > 1:
        rgba = np.repeat(np.repeat(rgba, upsample, axis=0), upsample, axis=1)
    return rgba


def map_figure(rgba: np.ndarray, extent_m: tuple[float, float, float, float], *, title: str, label: str,
               cmap: str, vmin: float, vmax: float) -> tuple[Figure, tuple[int, int, int, int]]:
    """A figure holding a coloured map area pixel for pixel, with axes in metres and a colour bar.

    Parameters
    ----------
    rgba : ndarray of uint8, shape (height, width, 4)
        The map area, image order (row 0 at the highest y).
    extent_m : tuple of float
        ``(x_min, x_max, y_min, y_max)`` the map area covers, metres.
    title, label : str
        Figure title; colour bar label.
    cmap : str
    vmin, vmax : float

    Returns
    -------
    figure : Figure
    data_box_px : tuple of int
        ``(left, top, width, height)`` of the map area in the saved image's pixels.
    """
    height, width = rgba.shape[:2]
    figure_w = width + MARGIN_LEFT_PX + MARGIN_RIGHT_PX
    lines = [wrapped for line in title.splitlines()
             for wrapped in textwrap.wrap(line, max(20, figure_w // TITLE_CHAR_PX)) or [""]]
    figure_h = height + MARGIN_BOTTOM_PX + MARGIN_TOP_PX + TITLE_LINE_PX * len(lines)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    figure = Figure(figsize=(figure_w / DPI, figure_h / DPI), dpi=DPI)
    canvas = FigureCanvasAgg(figure)
    figure.figimage(rgba, xo=MARGIN_LEFT_PX, yo=MARGIN_BOTTOM_PX, origin="upper")
    axes = figure.add_axes((MARGIN_LEFT_PX / figure_w, MARGIN_BOTTOM_PX / figure_h, width / figure_w,
                            height / figure_h))
    axes.patch.set_visible(False)           # the map area shows through the axes
    axes.spines[:].set_visible(False)       # and no frame line covers its edge pixels
    axes.set_xlim(extent_m[0], extent_m[1])
    axes.set_ylim(extent_m[2], extent_m[3])
    axes.set_xlabel("x (m, map frame)")
    axes.set_ylabel("y (m)")
    axes.set_title("\n".join(lines), fontsize=10)
    bar = figure.add_axes(((MARGIN_LEFT_PX + width + COLOUR_BAR_GAP_PX) / figure_w, MARGIN_BOTTOM_PX / figure_h,
                           COLOUR_BAR_WIDTH_PX / figure_w, height / figure_h))
    figure.colorbar(ScalarMappable(Normalize(vmin, vmax), cmap), cax=bar, label=label)
    image_h = canvas.get_width_height()[1]        # figimage's offsets count from the bottom
    return figure, (MARGIN_LEFT_PX, image_h - MARGIN_BOTTOM_PX - height, width, height)


class PngExporter:
    """Write ``map_mean.png`` (posterior mean occupancy) and ``map_variance.png``.

    Grey marks cells no scan observed. A map longer than ``max_pixels`` cells on a side is
    drawn as a downsampled overview (see the module's description); each PNG's ``radarmap``
    text chunk georeferences it (:func:`radarmap.mapio.read_map_png`).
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
            Longest side of the map area, in pixels; a larger map is drawn as an overview of
            ``k x k`` cells per pixel, ``k = ceil(longest side in cells / max_pixels)``.
        mean_reduction : {"max", "mean"}
            What an overview pixel of the mean shows of its observed cells: the maximum (thin
            walls stay visible) or the average.
        """

        prefix: str = "map"
        max_pixels: int = 1600
        mean_reduction: Literal["max", "mean"] = "max"

        def __post_init__(self) -> None:
            check_file_name("prefix", self.prefix)
            check_range("max_pixels", self.max_pixels, low=100, high=10000)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params

    def output_names(self) -> list[str]:
        return [f"{self.params.prefix}_{suffix}.png" for suffix in ("mean", "variance")]

    def export(self, occupancy_map: OccupancyMap, directory: Path) -> list[Path]:
        p = self.params
        spec = occupancy_map.spec
        k = downsample_factor(spec.shape, p.max_pixels)
        observed = occupancy_map.observations > 0
        # over the observed cells (a never-observed cell's variance may be NaN, the filter's prior)
        variance_max = float(np.nanmax(occupancy_map.variance[observed], initial=0.0))
        variance_max = variance_max if math.isfinite(variance_max) and variance_max > 0.0 else 1.0
        layers = [
            ("mean", occupancy_map.mean, p.mean_reduction, "mean occupancy", "P(occupied)", "gray_r", 0.0, 1.0),
            ("variance", occupancy_map.variance, "mean", f"variance: {occupancy_map.variance_meaning}",
             "variance", "magma", 0.0, variance_max),
        ]
        written = []
        for suffix, layer, statistic, title, label, cmap, vmin, vmax in layers:
            values, seen = reduce_layer(layer, observed, k, statistic=statistic)
            upsample = 1 if k > 1 else max(1, min(MIN_MAP_AREA_PX, p.max_pixels) // max(values.shape))
            rgba = layer_rgba(values, seen, cmap=cmap, vmin=vmin, vmax=vmax, upsample=upsample)
            extent = _overview_extent_m(occupancy_map, k, values.shape)
            figure, box = map_figure(rgba, extent, title=_title(title, k, spec.resolution_m), label=label,
                                     cmap=cmap, vmin=vmin, vmax=vmax)
            metadata = _png_metadata(occupancy_map, suffix, k, upsample, statistic, box, extent)
            path = directory / f"{p.prefix}_{suffix}.png"
            written.append(atomic_write(path, lambda tmp, f=figure, m=metadata: _save(f, tmp, m)))
        return written


def _save(figure: Figure, path: Path, metadata: dict[str, str]) -> None:
    # savefig's settings fixed: a matplotlibrc's dpi or bbox would resize the image under its
    # recorded data box
    import matplotlib

    with matplotlib.rc_context({"savefig.dpi": DPI, "savefig.bbox": "standard", "savefig.pad_inches": 0.1,
                                "savefig.facecolor": "white", "savefig.edgecolor": "white",
                                "savefig.transparent": False, "savefig.orientation": "portrait"}):
        figure.savefig(path, format="png", metadata=metadata)


def _overview_extent_m(occupancy_map: OccupancyMap, k: int, reduced_shape: tuple[int, int]) -> tuple[float, ...]:
    """``(x_min, x_max, y_min, y_max)`` of the overview: whole blocks, so it may pass the map's edge."""
    (x0, y0), cell_m = occupancy_map.spec.origin_m, occupancy_map.spec.resolution_m
    return x0, x0 + reduced_shape[1] * k * cell_m, y0, y0 + reduced_shape[0] * k * cell_m


def _scale_text(k: int, resolution_m: float, upsample: int = 1) -> str:
    if upsample > 1:
        return f"{upsample} x {upsample} pixels = 1 cell ({resolution_m:g} m)"
    if k == 1:
        return f"1 pixel = 1 cell ({resolution_m:g} m)"
    return f"overview: 1 pixel = {k} x {k} cells ({k * resolution_m:g} m)"


def _title(title: str, k: int, resolution_m: float) -> str:
    return title if k == 1 else f"{title}\n{_scale_text(k, resolution_m)}"


def _png_metadata(occupancy_map: OccupancyMap, layer: str, k: int, upsample: int, statistic: str,
                  box: tuple[int, int, int, int], extent_m: tuple[float, ...]) -> dict[str, str]:
    """The PNG text chunks: a line for people, and the georeferencing record as JSON."""
    spec = occupancy_map.spec
    reduction = "none" if k == 1 else f"{statistic} of the observed cells of each block"
    record = {
        "format_version": PNG_FORMAT_VERSION,
        "layer": layer,
        "resolution_m": spec.resolution_m,
        "origin_m": list(spec.origin_m),
        "map_shape": list(spec.shape),
        "downsample_factor": k,
        "upsample_factor": upsample,
        "pixel_size_m": spec.resolution_m * k / upsample,
        "reduction": reduction,
        "data_box_px": list(box),
        "data_extent_m": list(extent_m),
    }
    description = f"radarmap {layer}: {_scale_text(k, spec.resolution_m, upsample)}; reduction: {reduction}"
    return {"Description": description, PNG_METADATA_KEY: json.dumps(record)}
