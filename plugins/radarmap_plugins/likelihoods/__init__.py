"""Built-in measurement likelihood estimators."""

from radarmap import hookimpl

from .fixed_pd import FixedPdLikelihood


@hookimpl
def radarmap_likelihoods():
    return [FixedPdLikelihood]
