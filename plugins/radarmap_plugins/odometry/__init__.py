"""Built-in odometry: ``none`` (the source's poses) and ``cfear`` (radar odometry, method.md 10)."""

from radarmap import hookimpl

from .cfear import Cfear
from .none import SourcePoses


@hookimpl
def radarmap_odometry():
    """The built-in odometry classes.

    Returns
    -------
    list of type
    """
    return [SourcePoses, Cfear]
