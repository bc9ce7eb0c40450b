"""Built-in map exporters."""

from radarmap import hookimpl

from .nav2 import Nav2Exporter
from .npz import NpzExporter
from .png import PngExporter
from .tiles import TilesExporter


@hookimpl
def radarmap_exporters():
    return [NpzExporter, PngExporter, Nav2Exporter, TilesExporter]
