"""Built-in odometry: ``none`` (the source's poses, the default), ``cfear`` (radar odometry,
method.md 10) and ``kiss_icp`` (kiss-icp on the same returns; ``pip install 'radarmap[kiss]'``)."""

import radarmap
from radarmap import hookimpl

from .cfear import Cfear
from .kiss import EXTRA, PACKAGE, KissIcp
from .none import SourcePoses


@hookimpl
def radarmap_odometry():
    """The built-in odometry classes (kiss_icp as unavailable where kiss-icp is not installed).

    Returns
    -------
    list of type
    """
    kiss = KissIcp if radarmap.importable("kiss_icp") else radarmap.Unavailable(
        KissIcp.name, PACKAGE, EXTRA)
    return [SourcePoses, Cfear, kiss]
