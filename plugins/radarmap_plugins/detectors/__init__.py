"""Built-in detectors: a fixed threshold and the CA, OS, SO and GO CFAR detectors."""

from radarmap import hookimpl

from .cfar import CellAveragingCFAR, GreatestOfCFAR, OrderedStatisticCFAR, SmallestOfCFAR
from .fixed import FixedThresholdDetector


@hookimpl
def radarmap_detectors():
    """The built-in detector classes.

    Returns
    -------
    list of type
    """
    return [FixedThresholdDetector, CellAveragingCFAR, OrderedStatisticCFAR, GreatestOfCFAR, SmallestOfCFAR]
