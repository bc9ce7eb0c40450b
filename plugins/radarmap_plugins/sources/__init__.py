"""Built-in sources: the simulator and the Oxford, RADIATE and Boreas log readers, and ``radarmap simulate``."""

from radarmap import hookimpl

from .boreas import BoreasSource
from .command import add_simulate_command
from .oxford import OxfordSource
from .radiate import RadiateSource
from .simulator import SimulatorSource


@hookimpl
def radarmap_sources():
    return [SimulatorSource, OxfordSource, RadiateSource, BoreasSource]


@hookimpl
def radarmap_commands(subparsers):
    add_simulate_command(subparsers)
