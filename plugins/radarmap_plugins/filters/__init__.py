"""Built-in occupancy filters."""

from radarmap import hookimpl

from .binary_bayes import BinaryBayesFilter
from .evidential import EvidentialFilter
from .moment import MomentFilter
from .particle import ParticleFilter


@hookimpl
def radarmap_filters():
    """The built-in filter classes.

    Returns
    -------
    list of type
    """
    return [BinaryBayesFilter, ParticleFilter, MomentFilter, EvidentialFilter]
