"""Built-in sources."""

from radarmap import hookimpl

from .oxford import OxfordSource
from .simulator import SimulatorSource


@hookimpl
def radarmap_sources():
    return [SimulatorSource, OxfordSource]
