"""What the bench scripts share: a median timer and the numpy/scipy baselines of the CFAR
statistics (interior bins only, no factors: less work than the detectors do)."""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numba
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import ndimage

N_TRAIN, N_GUARD, RANK = 20, 2, 30
THREADS = (1, 2)
OXFORD = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "oxford-radar-robotcar-tiny"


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


def per_thread(function, repeats: int) -> list[float]:
    """:func:`median_ms` with numba limited to each of :data:`THREADS` in turn."""
    out = []
    for threads in THREADS:
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        out.append(median_ms(function, repeats))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return out


def oxford_scan_arguments(script: str, description: str, default_scan: int) -> argparse.Namespace:
    """``--repeats`` and ``--scan`` of a script timing real Oxford scans; stops with a message
    where the scans are absent."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--scan", type=int, default=default_scan)
    args = parser.parse_args()
    if not OXFORD.is_dir():
        raise SystemExit(f"bench/{script}: the real Oxford scans are not in {OXFORD}")
    return args


def print_rows(first_column: str, rows) -> None:
    """A markdown table of ``(name, (one thread, two threads or None), baseline, baseline ms or
    None)`` rows, with the one-thread ratio to the baseline."""
    print(f"| {first_column} | 1 thread, ms | 2 threads, ms | baseline (same process) | baseline, ms "
          "| 1 thread vs baseline |")
    print("|---|---|---|---|---|---|")
    for name, (one, two), baseline, baseline_ms in rows:
        ratio = "" if baseline_ms is None else f"{baseline_ms / one:.2f}x faster"
        print(f"| {name} | {one:.1f} | {'' if two is None else f'{two:.1f}'} | {baseline} "
              f"| {'' if baseline_ms is None else f'{baseline_ms:.1f}'} | {ratio} |")
