"""Built-in detectors."""

from radarmap import hookimpl

from .fixed import FixedThresholdDetector


@hookimpl
def radarmap_detectors():
    return [FixedThresholdDetector]
