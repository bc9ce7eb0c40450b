"""Detector speed on a full Navtech/Oxford-size scan, beside numpy/scipy baselines, on one core.

    python bench/detectors.py [--repeats 15]

Times ``detect()`` of every built-in detector on a 400 x 3768 scan of exponential noise
(N = 2 x 20 reference cells, 2 guard cells a side, OS rank 30, Pfa 1e-6) and, in the same
process, the baselines: ``sliding_window_view`` + ``np.partition`` for the OS statistic and
``scipy.ndimage.correlate1d`` for the CA mean (interior bins only, no factors: less work than
the detectors do). Prints a markdown table of median milliseconds per scan and the ratios.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from baselines import N_GUARD, N_TRAIN, RANK, correlate_ca, median_ms, partition_os  # noqa: E402
from scipy import ndimage  # noqa: E402

import radarmap  # noqa: E402

N_AZIMUTHS, N_BINS = 400, 3768


def rank_filter_os(power: np.ndarray) -> np.ndarray:
    footprint = np.ones((1, 2 * (N_TRAIN + N_GUARD) + 1), dtype=bool)
    footprint[0, N_TRAIN:N_TRAIN + 2 * N_GUARD + 1] = False
    return ndimage.rank_filter(power, RANK - 1, footprint=footprint, mode="constant")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    power = np.random.default_rng(0).exponential(1.0, (N_AZIMUTHS, N_BINS))
    baselines = {
        "numpy sliding_window_view + partition (OS)": median_ms(lambda: partition_os(power), max(3, args.repeats // 3)),
        "scipy.ndimage.correlate1d (CA)": median_ms(lambda: correlate_ca(power), args.repeats),
        "scipy.ndimage.rank_filter (OS)": median_ms(lambda: rank_filter_os(power), max(3, args.repeats // 3)),
    }
    rows = []
    for name in ("fixed", "ca", "os", "go", "so"):
        params = {"type": name, "pfa": 1e-6}
        if name != "fixed":
            params.update(n_train=N_TRAIN, n_guard=N_GUARD)
        if name == "os":
            params["rank"] = RANK
        detector = radarmap.create("detector", params)
        rows.append((name, median_ms(lambda d=detector: d.detect(power), args.repeats)))
    partition, correlate, rank = baselines.values()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "?"
    print(f"{N_AZIMUTHS} x {N_BINS} scan, one process on {cores} core(s), median of {args.repeats} runs\n")
    print("| detector | ms per scan | vs partition OS | vs correlate1d CA | vs rank_filter OS |")
    print("|---|---|---|---|---|")
    for name, ms in rows:
        print(f"| `{name}` | {ms:.1f} | {partition / ms:.1f}x faster | {correlate / ms:.2f}x | {rank / ms:.1f}x faster |")
    print()
    for label, ms in baselines.items():
        print(f"- {label}: {ms:.1f} ms")


if __name__ == "__main__":
    main()
