"""radarmap-example-plugin: a censored-mean CFAR detector, ``detector: {type: censored_mean}``."""

from radarmap import hookimpl

from .censored_mean import CensoredMeanCFAR


@hookimpl
def radarmap_detectors():
    return [CensoredMeanCFAR]
