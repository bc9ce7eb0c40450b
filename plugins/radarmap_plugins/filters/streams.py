"""Random streams keyed by (update key, cell), for kernels that update cells in parallel.

A numpy ``Generator`` is one sequential stream: cells drawing from it in turn cannot be updated
on two cores, nor give the same draws for any thread count. Here every cell of an update draws
from its own xoshiro256++ generator (Blackman and Vigna, "Scrambled linear pseudorandom number
generators", 2021), seeded by SplitMix64 from the update's 64-bit key (one draw of the run's
``Generator``) and the cell's position in the update. A cell's draws then depend on the run's
seed, the update and the cell only.

The samplers are exact (rejection, or inversion of closed forms): uniforms in [0, 1) with 53
random bits; standard normals by the ziggurat (Marsaglia and Tsang 2000, with Doornik's 2005
correction: the layer and the abscissa from separate bits); Gamma by Marsaglia and Tsang (2000)
with the boost ``G(a) = G(a + 1) U^(1/a)`` for a < 1, in logarithms; Beta as ``X / (X + Y)`` of
two Gammas, also from logarithms so that a shape near 0 does not underflow. A stream's state is
a tuple of four uint64 that every sampler takes and returns advanced: a tuple stays in
registers, where an array would go through memory on every draw.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_TO_UNIT = 2.0 ** -53


def _ziggurat_tables(layers: int, tail_start: float, layer_area: float) -> tuple[np.ndarray, np.ndarray]:
    """Edges ``x`` (layers + 1, decreasing, x[layers] = 0) of the ziggurat of equal-area layers
    under exp(-x^2 / 2), and the ratios ``x[i + 1] / x[i]``. Layer 0 is the base strip with the
    tail, its ``x[0]`` the width of a rectangle of the layers' area (Doornik's layout)."""
    x = np.zeros(layers + 1)
    f = math.exp(-0.5 * tail_start * tail_start)
    x[0], x[1] = layer_area / f, tail_start
    for i in range(2, layers):
        x[i] = math.sqrt(-2.0 * math.log(layer_area / x[i - 1] + f))
        f = math.exp(-0.5 * x[i] * x[i])
    return x, x[1:] / x[:-1]


# 128 layers: the tail's start R and the layers' area V of Doornik (2005), "An improved
# ziggurat method to generate normal random samples".
_ZIG_R = 3.442619855899
_ZIG_X, _ZIG_RATIO = _ziggurat_tables(128, _ZIG_R, 9.91256303526217e-3)


@numba.njit(cache=True, nogil=True, inline="always")
def _mix(z):
    """SplitMix64's output function, a bijection of uint64."""
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, nogil=True, inline="always")
def seed(key, index):
    """The state of stream ``index`` of ``key``.

    Parameters
    ----------
    key : uint64
        The update's key.
    index : int
        The stream's number within the update, >= 0.

    Returns
    -------
    tuple of 4 uint64
        The stream's state.
    """
    x = np.uint64(key) ^ _mix(np.uint64(index) + np.uint64(1))
    return (_mix(x + _GOLDEN), _mix(x + _GOLDEN * np.uint64(2)), _mix(x + _GOLDEN * np.uint64(3)),
            _mix(x + _GOLDEN * np.uint64(4)))


@numba.njit(cache=True, nogil=True, inline="always")
def next_bits(state):
    """64 random bits and the advanced state (xoshiro256++: every bit usable)."""
    s0, s1, s2, s3 = state
    total = s0 + s3
    result = ((total << np.uint64(23)) | (total >> np.uint64(41))) + s0
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = (s3 << np.uint64(45)) | (s3 >> np.uint64(19))
    return result, (s0, s1, s2, s3)


@numba.njit(cache=True, nogil=True, inline="always")
def _unit(bits):
    """The top 53 of 64 bits as a float in [0, 1)."""
    return float(bits >> np.uint64(11)) * _TO_UNIT


@numba.njit(cache=True, nogil=True, inline="always")
def uniform(state):
    """A uniform draw in [0, 1) and the advanced state."""
    bits, state = next_bits(state)
    return _unit(bits), state


@numba.njit(cache=True, nogil=True)
def _normal_tail(from_x, negative, state):
    """A draw of the normal's tail beyond ``from_x`` (Marsaglia 1964) and the advanced state."""
    while True:
        u, state = uniform(state)
        v, state = uniform(state)
        x = math.log(1.0 - u) / from_x
        if -2.0 * math.log(1.0 - v) >= x * x:
            return (x - from_x if negative else from_x - x), state


@numba.njit(cache=True, nogil=True, inline="always")
def normal(state):
    """A standard normal draw by the ziggurat, and the advanced state: one 64-bit draw gives
    the layer (its low 7 bits) and the abscissa (its top 53), accepted at once 99 % of the
    time."""
    while True:
        bits, state = next_bits(state)
        i = int(bits & np.uint64(127))
        u = 2.0 * _unit(bits) - 1.0
        if abs(u) < _ZIG_RATIO[i]:
            return u * _ZIG_X[i], state
        if i == 0:
            return _normal_tail(_ZIG_R, u < 0.0, state)
        x = u * _ZIG_X[i]
        f0 = math.exp(-0.5 * (_ZIG_X[i] * _ZIG_X[i] - x * x))
        f1 = math.exp(-0.5 * (_ZIG_X[i + 1] * _ZIG_X[i + 1] - x * x))
        v, state = uniform(state)
        if f1 + v * (f0 - f1) < 1.0:
            return x, state


@numba.njit(cache=True, nogil=True, inline="always")
def gamma_constants(shape):
    """What a Gamma(shape, 1) draw needs of its shape alone, computed once for many draws:
    Marsaglia and Tsang's ``d`` and ``c``, ``log d``, and the shape itself where it is below 1
    (0 otherwise); ``d`` is NaN for a shape that is not a positive finite number."""
    if not 0.0 < shape < math.inf:
        return math.nan, math.nan, math.nan, 0.0
    small = 0.0
    if shape < 1.0:
        small = shape
        shape += 1.0
    d = shape - 1.0 / 3.0
    return d, 1.0 / math.sqrt(9.0 * d), math.log(d), small


@numba.njit(cache=True, nogil=True, inline="always")
def log_gamma_prepared(constants, state):
    """:func:`log_gamma_draw` from the shape's :func:`gamma_constants`."""
    d, c, log_d, small = constants
    if math.isnan(d):
        return math.nan, state
    boost = 0.0
    if small > 0.0:
        u, state = uniform(state)
        boost = math.log(1.0 - u) / small
    while True:
        x, state = normal(state)
        v = 1.0 + c * x
        if v <= 0.0:
            continue
        v = v * v * v
        u, state = uniform(state)
        # Marsaglia and Tsang's squeeze, 1 - 0.0331 x^4, lies inside the acceptance region (whose
        # bound falls as exp(-x^4 / (108 d)) at small x, slower for d >= 2/3), so it accepts the
        # same draws as the test after it, without its logarithms; the two could part only where
        # both bounds round to 1 (x within about 1e-4 of 0, 1 - u within an ulp of 1)
        if 1.0 - u < 1.0 - 0.0331 * (x * x) * (x * x):
            return log_d + math.log(v) + boost, state
        log_v = math.log(v)
        if math.log(1.0 - u) < 0.5 * x * x + d - d * v + d * log_v:
            return log_d + log_v + boost, state


@numba.njit(cache=True, nogil=True)
def log_gamma_draw(shape, state):
    """The logarithm of a Gamma(shape, 1) draw, shape > 0, and the advanced state (Marsaglia
    and Tsang; for shape < 1, log G(shape + 1) + log(U) / shape). NaN for a shape that is not a
    positive finite number."""
    return log_gamma_prepared(gamma_constants(shape), state)


@numba.njit(cache=True, nogil=True, inline="always")
def beta_prepared(constants_a, constants_b, state):
    """:func:`beta` from the shapes' :func:`gamma_constants`."""
    log_x, state = log_gamma_prepared(constants_a, state)
    log_y, state = log_gamma_prepared(constants_b, state)
    if math.isnan(log_x) or math.isnan(log_y):
        return math.nan, state
    if log_y - log_x > 745.0:
        return 0.0, state
    return 1.0 / (1.0 + math.exp(log_y - log_x)), state


@numba.njit(cache=True, nogil=True)
def beta(a, b, state):
    """A Beta(a, b) draw, a, b > 0, and the advanced state: X / (X + Y) of Gamma draws, from
    their logarithms (NaN for shapes that are not positive finite numbers)."""
    return beta_prepared(gamma_constants(a), gamma_constants(b), state)


@numba.njit(cache=True)
def draws(kind, key, index, n, a, b):
    """``n`` draws of stream ``index`` of ``key``, for tests and references.

    Parameters
    ----------
    kind : int
        0 uniform in [0, 1), 1 standard normal, 2 Beta(a, b), 3 log of Gamma(a).
    key : uint64
    index : int
    n : int
    a, b : float
        The shapes of kinds 2 and 3 (ignored by the others).

    Returns
    -------
    ndarray of float64, shape (n,)
    """
    state = seed(key, index)
    out = np.empty(n)
    for i in range(n):
        if kind == 0:
            out[i], state = uniform(state)
        elif kind == 1:
            out[i], state = normal(state)
        elif kind == 2:
            out[i], state = beta(a, b, state)
        else:
            out[i], state = log_gamma_draw(a, state)
    return out


def draw_key(rng: np.random.Generator) -> np.uint64:
    """One update's key, drawn from the run's generator.

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    numpy.uint64
    """
    return rng.integers(0, 2**64 - 1, dtype=np.uint64, endpoint=True)
