"""Built-in noise models."""

from radarmap import hookimpl

from .exponential import ExponentialNoise


@hookimpl
def radarmap_noise_models():
    return [ExponentialNoise]
