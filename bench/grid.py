"""A growing map against a fixed grid of the same extent: projection and filter time per scan.

    python bench/grid.py [--repeats 3]

On full-size scans (the 11 real Oxford scans, 400 x 3768 bins, where ../shared/data/real holds
them; otherwise simulated scans of that size), OS-CFAR and Swerling I likelihoods computed once
per scan, then per scan: the projection onto the map, and each filter's update, once on a
growing map (64 x 64 blocks) and once on the bounded grid of the growing map's extent. Both
maps come out equal cell for cell (tests/test_grid.py); this measures what the blocks cost.
One core; medians of ``--repeats`` passes over the scans.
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
from radarmap import BlockStore, BuildContext, GridSpec  # noqa: E402
from radarmap.projection import project_to_grid  # noqa: E402

OXFORD = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "oxford-radar-robotcar-tiny"
FILTERS = {"binary_bayes": {"type": "binary_bayes"}, "moment": {"type": "moment"},
           "particle (100)": {"type": "particle", "n_particles": 100}}
RESOLUTION_M = 0.5


def scans_and_decisions():
    context = BuildContext(GridSpec(), np.random.default_rng(0))
    if OXFORD.is_dir():
        source, what = radarmap.create("source", {"type": "oxford", "path": str(OXFORD)}, context=context), "Oxford"
    else:
        source = radarmap.create("source", {"type": "simulator", "n_scans": 11, "n_azimuths": 400, "n_bins": 3768,
                                            "resolution_m": 0.0432}, context=context)
        what = "simulated"
    noise = radarmap.create("noise_model", "exponential", context=context)
    detector = radarmap.create("detector", {"type": "os", "pfa": 1e-6, "n_train": 20, "n_guard": 2}, context=context)
    likelihood = radarmap.create("likelihood", "swerling1", context=context)
    out = []
    for scan in source:
        power = noise.whiten(scan.power, scan.ranges_m)
        detections = detector.detect(power)
        out.append((scan, detections, likelihood.estimate(power, detections, detector)))
    return what, out


def one_pass(steps, spec: GridSpec, section) -> tuple[list[float], list[float], BlockStore]:
    store = BlockStore(spec)
    filt = radarmap.create("filter", section, context=BuildContext(spec, np.random.default_rng(1), store=store))
    projection, update = [], []
    for scan, detections, likelihoods in steps:
        start = time.perf_counter()
        m = project_to_grid(scan, detections, likelihoods, store)
        middle = time.perf_counter()
        filt.update(m)
        projection.append(middle - start)
        update.append(time.perf_counter() - middle)
    return projection, update, store


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    what, steps = scans_and_decisions()
    growing = GridSpec(resolution_m=RESOLUTION_M)
    one_pass(steps[:2], growing, FILTERS["binary_bayes"])                   # compile, warm caches
    extent = one_pass(steps, growing, FILTERS["binary_bayes"])[2].map_spec()
    fixed = GridSpec(resolution_m=RESOLUTION_M, size_m=extent.size_m, origin_m=extent.origin_m)
    print(f"{len(steps)} {what} scans of {steps[0][0].power.shape[0]} x {steps[0][0].power.shape[1]} bins, "
          f"{RESOLUTION_M} m cells, extent {extent.shape[1]} x {extent.shape[0]} cells; ms per scan, medians of "
          f"{args.repeats} passes")
    print(f"{'filter':<16} {'projection fixed':>17} {'growing':>8} {'ratio':>6} {'update fixed':>13} "
          f"{'growing':>8} {'ratio':>6}")
    for label, section in FILTERS.items():
        rows = {}
        for name, spec in (("fixed", fixed), ("growing", growing)):
            passes = [one_pass(steps, spec, section) for _ in range(args.repeats)]
            rows[name] = [1e3 * statistics.median([statistics.mean(p[i]) for p in passes]) for i in (0, 1)]
        (pf, uf), (pg, ug) = rows["fixed"], rows["growing"]
        print(f"{label:<16} {pf:17.1f} {pg:8.1f} {pg / pf:6.2f} {uf:13.1f} {ug:8.1f} {ug / uf:6.2f}")


if __name__ == "__main__":
    main()
