"""The RADIATE sample without and with radar odometry: the comb of copies, and cfear's map.

    python examples/radiate_odometry.py

Maps the 18 RADIATE scans in ../shared/data/real with configs/recommended.yaml (its source set
to them, 0.25 m cells) twice: with the source's identity poses (``odometry: none``) and with
``odometry: cfear`` at its defaults, and
writes docs/figures/radiate_odometry.png (RADIATE states no licence for its data; the figure is
made from it). Prints the scan-to-scan alignment measure of examples/oxford_conventions.py (the
median distance of one scan's strong returns to their nearest neighbours in another's, in the
map frame, over every pair of scans three or more apart) for both.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import radarmap
from radarmap.geometry import bin_positions
from radarmap.metrics import alignment_distance
from radarmap.pipeline import build_pipeline
from radarmap.trajectory import read_tum

REPO = Path(__file__).resolve().parents[1]
RADIATE = REPO.parent / "shared" / "data" / "real" / "radiate-tiny-foggy"
CONFIG = REPO / "configs" / "recommended.yaml"
SOURCE = [f"source={{type: radiate, path: {RADIATE}}}", "grid.resolution_m=0.25"]
FIGURE = REPO / "docs" / "figures" / "radiate_odometry.png"
STRONG_DB, RADIUS_M, MIN_GAP = 30.0, 80.0, 3
RUNS = {"identity poses (odometry: none)": "none", "cfear": "cfear"}


def scans_with_poses(odometry: str) -> list[radarmap.Scan]:
    pipeline = build_pipeline(radarmap.read_config(CONFIG, [*SOURCE, f"odometry.type={odometry}"])).pipeline
    return [pipeline.odometry.estimate(scan) for scan in pipeline.source]


def alignment(scans: list[radarmap.Scan]) -> float:
    points = []
    for scan in scans:
        p = bin_positions(scan, 10.0 * np.log10(np.maximum(scan.power, 1e-30)) > STRONG_DB)
        centre = scan.pose.as_array()[:2]
        points.append(p[np.hypot(*(p - centre).T) < RADIUS_M])
    pairs = [(i, j) for i in range(len(scans)) for j in range(i + MIN_GAP, len(scans))]
    return float(np.mean([alignment_distance(points[i], points[j]) for i, j in pairs]))


def main() -> dict[str, float]:
    if not RADIATE.is_dir():
        sys.exit(f"examples/radiate_odometry.py: the RADIATE scans are not in {RADIATE}")
    figure = Figure(figsize=(12, 6.2), layout="constrained")
    axes = figure.subplots(1, 2, sharex=True, sharey=True)
    measures = {}
    for ax, (title, odometry) in zip(axes, RUNS.items()):
        measures[title] = alignment(scans_with_poses(odometry))
        with tempfile.TemporaryDirectory() as out:
            occupancy = radarmap.run(CONFIG, overrides=[*SOURCE, f"odometry.type={odometry}", "output.exporters=[]"],
                                     out=out).occupancy_map
            trajectory = read_tum(Path(out) / "trajectory.tum")
        shown = np.ma.masked_where(occupancy.observations == 0, occupancy.mean)
        ax.imshow(shown, origin="lower", extent=occupancy.spec.extent_m(), vmin=0.0, vmax=1.0, cmap="gray_r",
                  interpolation="nearest")
        ax.plot(trajectory.poses[:, 0], trajectory.poses[:, 1], "-", color="tab:red", lw=1.5, label="trajectory")
        ax.set_title(f"{title}\nalignment of scans {MIN_GAP}+ apart: {measures[title]:.2f} m", fontsize=10)
        ax.set_xlabel("x (m)")
        ax.set_xlim(-60, 90)
        ax.set_ylim(-60, 60)
        ax.legend(loc="lower right", fontsize=8)
    axes[0].set_ylabel("y (m)")
    figure.suptitle("RADIATE fog_6_0, 18 scans (about 45 m of drive), configs/recommended.yaml: occupancy mean "
                    "(figure made from the RADIATE data, which state no licence)", fontsize=11)
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(figure).print_png(str(FIGURE))
    print("| poses | alignment of scans 3 or more apart (m) |")
    print("|---|---|")
    for title, value in measures.items():
        print(f"| {title} | {value:.3f} |")
    return measures


if __name__ == "__main__":
    main()
