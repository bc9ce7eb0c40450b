"""Built-in noise models: exponential power, Rayleigh envelope, Weibull clutter."""

from radarmap import hookimpl

from .exponential import ExponentialNoise
from .rayleigh import RayleighNoise
from .weibull import WeibullNoise


@hookimpl
def radarmap_noise_models():
    """The built-in noise model classes.

    Returns
    -------
    list of type
    """
    return [ExponentialNoise, RayleighNoise, WeibullNoise]
