"""Elementwise libm: the C library's functions, as the compiled kernels call them.

numpy brings vector versions of its own for some functions (``exp``, ``log`` with AVX-512),
whose last bit can differ from libm's; which it uses depends on the machine. Python's ``math``
calls libm, as numba does: a kernel that repeats numpy's expressions with libm is bit for bit
these, on any machine, and within a few units in the last place of numpy's.
"""

from __future__ import annotations

import math

import numpy as np


def elementwise(function, *arrays: np.ndarray) -> np.ndarray:
    """``function`` (of :mod:`math`) applied to every element, as float64 of the broadcast shape."""
    with np.errstate(all="ignore"):                 # C's inf and NaN, as the kernels give them
        return np.frompyfunc(function, len(arrays), 1)(*arrays).astype(np.float64)


def exp(x: np.ndarray) -> np.ndarray:
    return elementwise(_exp, np.asarray(x, dtype=np.float64))


def expm1(x: np.ndarray) -> np.ndarray:
    return elementwise(_expm1, np.asarray(x, dtype=np.float64))


def log(x: np.ndarray) -> np.ndarray:
    return elementwise(_log, np.asarray(x, dtype=np.float64))


def log1p(x: np.ndarray) -> np.ndarray:
    return elementwise(_log1p, np.asarray(x, dtype=np.float64))


# math raises where C returns inf, 0 or NaN; these give C's values
def _exp(x: float) -> float:
    try:
        return math.exp(x)
    except OverflowError:
        return math.inf


def _expm1(x: float) -> float:
    try:
        return math.expm1(x)
    except OverflowError:
        return math.inf


def _log(x: float) -> float:
    if x == 0.0:
        return -math.inf
    return math.log(x) if x >= 0.0 or math.isnan(x) else math.nan


def _log1p(x: float) -> float:
    if x == -1.0:
        return -math.inf
    return math.log1p(x) if x > -1.0 or math.isnan(x) else math.nan
