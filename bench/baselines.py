"""What the bench scripts share: a median timer and the numpy/scipy baselines of the CFAR
statistics (interior bins only, no factors: less work than the detectors do)."""

from __future__ import annotations

import statistics
import time

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import ndimage

N_TRAIN, N_GUARD, RANK = 20, 2, 30


def median_ms(function, repeats: int) -> float:
    """Median milliseconds of ``repeats`` calls, after one call not counted (compilation, caches)."""
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def partition_os(power: np.ndarray) -> np.ndarray:
    """The OS statistic by ``sliding_window_view`` and ``np.partition``."""
    windows = sliding_window_view(power, 2 * (N_TRAIN + N_GUARD) + 1, axis=1)
    reference = np.concatenate([windows[..., :N_TRAIN], windows[..., N_TRAIN + 2 * N_GUARD + 1:]], axis=-1)
    return np.partition(reference, RANK - 1, axis=-1)[..., RANK - 1]


def correlate_ca(power: np.ndarray) -> np.ndarray:
    """The CA mean by ``scipy.ndimage.correlate1d``."""
    kernel = np.ones(2 * (N_TRAIN + N_GUARD) + 1)
    kernel[N_TRAIN:N_TRAIN + 2 * N_GUARD + 1] = 0.0
    return ndimage.correlate1d(power, kernel / kernel.sum(), axis=1, mode="constant")
