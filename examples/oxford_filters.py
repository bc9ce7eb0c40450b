"""The 11 real Oxford scans mapped with each filter: mean and variance images.

    python examples/oxford_filters.py [path/to/oxford-radar-robotcar-tiny]

OS-CFAR with the paper's settings and the Swerling I likelihoods, on a 0.25 m grid over the
street (110 m x 90 m around the 20 m driven), beside the classical constant-likelihood
log-odds map. Writes docs/figures/oxford_filters.png and prints each run's time per scan.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import radarmap

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO.parent / "shared" / "data" / "real" / "oxford-radar-robotcar-tiny"
COMMON = ["detector.type=os", "detector.pfa=1e-6", "detector.n_train=20", "detector.n_guard=2",
          "grid.resolution_m=0.25", "grid.size_m=[110, 90]", "grid.origin_m=[-40, -45]", "output.exporters=[npz]"]
VARIANTS = {
    "log-odds, constant 0.7/0.4 (classical)": ["likelihood.type=constant", "filter.type=binary_bayes"],
    "particle, swerling1 (paper)": ["likelihood.type=swerling1", "filter.type=particle"],
    "particle, swerling1, misses at a 30 dB prior": ["likelihood.type=swerling1", "likelihood.non_detection=snr_prior",
                                                     "likelihood.prior_snr_db=30", "likelihood.shadow_snr_db=null",
                                                     "filter.type=particle"],
    "moment, swerling1": ["likelihood.type=swerling1", "filter.type=moment"],
    "evidential, swerling1": ["likelihood.type=swerling1", "filter.type=evidential"],
}


def main(path: Path = DEFAULT) -> None:
    rows = []
    for label, overrides in VARIANTS.items():
        with tempfile.TemporaryDirectory() as out:
            report = radarmap.run(REPO / "configs" / "oxford.yaml", overrides=[f"source.path={path}", *COMMON, *overrides],
                                  out=out)
        rows.append((label, report.occupancy_map, report.record["timings_ms_per_scan"]))
        print(f"{label}: {sum(report.record['timings_ms_per_scan'].values()):.0f} ms per scan", file=sys.stderr)
    figure = Figure(figsize=(12, 4.2 * len(rows)), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(len(rows), 2)
    for row, (label, occupancy, _) in enumerate(rows):
        for col, (layer, cmap, name) in enumerate([(occupancy.mean, "gray_r", "mean"),
                                                    (occupancy.variance, "magma", "variance")]):
            ax = axes[row, col]
            shown = np.ma.masked_where(occupancy.observations == 0, layer)
            vmax = 1.0 if col == 0 else max(float(layer.max()), 1e-9)
            image = ax.imshow(shown, origin="lower", extent=occupancy.spec.extent_m(), interpolation="nearest",
                              cmap=matplotlib.colormaps[cmap].with_extremes(bad="#b0b0b0"), vmin=0.0, vmax=vmax)
            ax.set_title(f"{label}: {name}", fontsize=9)
            figure.colorbar(image, ax=ax, shrink=0.8)
    figure.suptitle("11 Oxford Radar RobotCar scans (CC BY-NC-SA 4.0, Barnes et al., ICRA 2020), OS-CFAR Pfa 1e-6",
                    fontsize=10)
    figure.savefig(REPO / "docs" / "figures" / "oxford_filters.png", dpi=70)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT)
