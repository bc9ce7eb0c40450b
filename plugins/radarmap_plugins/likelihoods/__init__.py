"""Built-in measurement likelihood estimators."""

from radarmap import hookimpl

from .constant import ConstantLikelihood
from .fixed_pd import FixedPdLikelihood
from .swerling1 import Swerling1Likelihood


@hookimpl
def radarmap_likelihoods():
    """The built-in likelihood estimator classes.

    Returns
    -------
    list of type
    """
    return [Swerling1Likelihood, ConstantLikelihood, FixedPdLikelihood]
