"""Built-in sources."""

from radarmap import hookimpl

from .boreas import BoreasSource
from .navtech import NavtechSource
from .oxford import OxfordSource
from .radiate import RadiateSource
from .rosbag import RosbagSource
from .simulator import SimulatorSource


@hookimpl
def radarmap_sources():
    return [SimulatorSource, OxfordSource, RadiateSource, BoreasSource, NavtechSource, RosbagSource]
