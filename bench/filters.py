"""Filter throughput, and the whole pipeline on Oxford-size scans, on one core.

    python bench/filters.py [--repeats 5]

1. Each filter's ``update()`` on 200 000 cells (cells per second): 5 % detections with
   theta_d 0.6 +- 0.15, the rest noise-like misses with theta_d 1e-5 +- 1e-4, theta_fa 1e-6.
2. The pipeline on 400 x 3768 scans (the real Oxford scans where ../shared/data/real holds them,
   otherwise the simulator at that size), 0.5 m grid over the 163 m range: OS-CFAR, Swerling I
   likelihoods, the particle filter at 100 particles; scans per second and the time per stage.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import radarmap  # noqa: E402
from radarmap import BuildContext, CellMeasurements, GridSpec  # noqa: E402
from radarmap.config import RawConfig  # noqa: E402
from radarmap.pipeline import build_pipeline  # noqa: E402

OXFORD = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "oxford-radar-robotcar-tiny"
N_CELLS = 200_000
FILTERS = {
    "binary_bayes": {"type": "binary_bayes"},
    "moment": {"type": "moment"},
    "evidential": {"type": "evidential"},
    "particle (100, paired)": {"type": "particle", "n_particles": 100},
    "particle (100 x 10, full)": {"type": "particle", "n_particles": 100, "mixing": "full", "n_likelihood_samples": 10},
}


def measurements(rng: np.random.Generator) -> CellMeasurements:
    hit = rng.random(N_CELLS) < 0.05
    theta_d = np.where(hit, 0.6, 1e-5)
    theta_d_std = np.where(hit, 0.15, 1e-4)
    return CellMeasurements(np.arange(N_CELLS), hit, theta_d, theta_d_std, np.full(N_CELLS, 1e-6),
                            np.zeros(N_CELLS), np.ones(N_CELLS, dtype=np.intp))


def filter_throughput(repeats: int) -> list[tuple[str, float]]:
    rng = np.random.default_rng(0)
    grid = GridSpec(resolution_m=1.0, size_m=(float(N_CELLS), 1.0))
    rows = []
    for label, section in FILTERS.items():
        filt = radarmap.create("filter", section, context=BuildContext(grid, np.random.default_rng(1)))
        m = measurements(rng)
        filt.update(m)                                   # warm-up: compilation, first allocation
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            filt.update(m)
            times.append(time.perf_counter() - start)
        rows.append((label, N_CELLS / statistics.median(times)))
    return rows


def pipeline_rate() -> tuple[str, int, float, dict[str, float]]:
    if OXFORD.is_dir():
        source, what = {"type": "oxford", "path": str(OXFORD)}, "11 real Oxford scans"
    else:
        source = {"type": "simulator", "scene": "carpark", "n_scans": 12, "n_azimuths": 400, "n_bins": 3768,
                  "resolution_m": 0.0432}
        what = "12 simulated scans of Oxford size"
    config = {
        "source": source, "noise_model": "exponential",
        "detector": {"type": "os", "pfa": 1e-6, "n_train": 20, "n_guard": 2},
        "likelihood": "swerling1", "filter": {"type": "particle", "n_particles": 100},
        "grid": {"resolution_m": 0.5, "size_m": [350.0, 330.0], "origin_m": [-165.0, -165.0]},
    }
    pipeline = build_pipeline(RawConfig(config, None, "bench")).pipeline
    steps = list(pipeline.steps())
    timed = steps[1:]                                    # the first scan compiles the kernels
    per_stage = {stage: 1e3 * statistics.mean(s.timings_s.get(stage, 0.0) for s in timed) for stage in timed[0].timings_s}
    return what, len(timed), 1e3 / sum(per_stage.values()), per_stage


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    rows = filter_throughput(args.repeats)
    rate = dict(rows)
    print(f"filter update, {N_CELLS} cells, median of {args.repeats}, one core\n")
    print("| filter | million cells per second | time per 200 000 cells (ms) |")
    print("|---|---|---|")
    for label, cells_per_s in rows:
        print(f"| `{label}` | {cells_per_s / 1e6:.2f} | {1e3 * N_CELLS / cells_per_s:.1f} |")
    print(f"\nmoment filter vs particle filter at 100 particles: "
          f"{rate['moment'] / rate['particle (100, paired)']:.0f} times faster\n")
    what, n, scans_per_s, per_stage = pipeline_rate()
    print(f"pipeline on {what} (mean of {n} after the first), 0.5 m grid, OS-CFAR, swerling1, particle 100:"
          f" {scans_per_s:.2f} scans per second\n")
    print("| stage | ms per scan |")
    print("|---|---|")
    for stage, ms in per_stage.items():
        print(f"| {stage} | {ms:.0f} |")


if __name__ == "__main__":
    main()
