"""The rosbag room: the ``rosbag`` source, Navtech radar from ROS 1 and ROS 2 bags.

- :mod:`.messages`: the message definitions read, and the typestores that know them;
- :mod:`.decoding`: a decoder for each message type;
- :mod:`.source`: the ``rosbag`` source, assembling revolutions with the Navtech room's assembler.

It needs the optional package ``rosbags`` (``pip install 'radarmap[ros]'``). Without it the
plugin registers :class:`radarmap.Unavailable` in place of the source, so a config asking for
``rosbag`` is told what to install, and nothing else of ``rosbags`` is imported.
"""

import radarmap
from radarmap import hookimpl


@hookimpl
def radarmap_sources():
    if not radarmap.importable("rosbags"):
        return [radarmap.Unavailable("rosbag", "rosbags", "ros")]
    from .source import RosbagSource

    return [RosbagSource]
