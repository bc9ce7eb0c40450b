"""The Navtech room: the live radar source (``navtech``) and everything it stands on.

- :mod:`.codec`: the Colossus wire protocol's messages, as bytes (navtech-protocol.md);
- :mod:`.counts`: the power scale and encoder parameters every Navtech source takes;
- :mod:`.assembler`: per-azimuth rows into revolutions, for the live radar and for recordings;
- :mod:`.source`: the ``navtech`` source, a client of a radar over TCP;
- :mod:`.emulator` and :mod:`.command`: ``radarmap emulate``, a radar on loopback.
"""

from radarmap import hookimpl

from .command import add_emulate_command
from .source import NavtechSource


@hookimpl
def radarmap_sources():
    return [NavtechSource]


@hookimpl
def radarmap_commands(subparsers):
    add_emulate_command(subparsers)
