"""Built-in occupancy filters."""

from radarmap import hookimpl

from .binary_bayes import BinaryBayesFilter


@hookimpl
def radarmap_filters():
    return [BinaryBayesFilter]
