"""Make the README's figures and metric table. Run from the repository root:

    python examples/make_figures.py

Writes docs/figures/*.png and prints the car park metrics as a markdown table. The Oxford
figures need ../shared/data/real (they are skipped, with a note, when it is absent).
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
from radarmap.geometry import bin_positions
from radarmap.pipeline import build_pipeline

REPO = Path(__file__).resolve().parents[1]
FIGURES = REPO / "docs" / "figures"
OXFORD = REPO.parent / "shared" / "data" / "real" / "oxford-radar-robotcar-tiny"
RECOMMENDED = REPO / "configs" / "recommended.yaml"

CARPARK_RUNS = {
    "binary_bayes, no clamping (default.yaml)": [],
    "binary_bayes, OctoMap clamping": ["filter.clamp_min=0.1192", "filter.clamp_max=0.971"],
}


def run(config: Path, overrides: list[str]) -> radarmap.OccupancyMap:
    with tempfile.TemporaryDirectory() as out:
        report = radarmap.run(config, overrides=overrides, out=out)
    return report.occupancy_map, report.record


def panel(axes, layer, occupancy_map, title, cmap="gray_r", vmin=0.0, vmax=1.0, observed=True):
    shown = np.ma.masked_where(occupancy_map.observations == 0, layer) if observed else layer
    image = axes.imshow(shown, origin="lower", extent=occupancy_map.spec.extent_m(), vmin=vmin, vmax=vmax,
                        cmap=matplotlib.colormaps[cmap].with_extremes(bad="#b0b0b0"), interpolation="nearest")
    axes.set_title(title, fontsize=10)
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    return image


def maps_auc(maps: dict) -> list[float]:
    return [record["metrics"]["roc_auc"] for _, record in maps.values()]


def carpark() -> str:
    maps = {name: run(REPO / "configs" / "default.yaml", overrides) for name, overrides in CARPARK_RUNS.items()}
    (default_map, record), (clamped_map, _) = maps.values()
    source = build_pipeline(radarmap.read_config(REPO / "configs" / "default.yaml")).pipeline.source
    truth = source.ground_truth(default_map.spec)

    figure = Figure(figsize=(10, 12), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(3, 1)
    rows = [
        (truth.occupied.astype(float), default_map, "ground truth (simulated car park)", False),
        (default_map.mean, default_map, "mean occupancy: fixed detector, pd 0.7, binary Bayes without clamping "
         f"(ROC AUC {record['metrics']['roc_auc']:.3f})", True),
        (clamped_map.mean, clamped_map, "the same with OctoMap's clamping: walls last seen through the cars "
         f"are erased (ROC AUC {maps_auc(maps)[1]:.3f})", True),
    ]
    for ax, (layer, occupancy_map, title, observed) in zip(axes, rows):
        image = panel(ax, layer, occupancy_map, title, observed=observed)
        figure.colorbar(image, ax=ax, label="occupied" if not observed else "P(occupied)", shrink=0.9)
    path = source.map_poses(np.arange(source.params.n_scans) / source.params.scan_rate_hz)
    axes[1].plot(path[:, 0], path[:, 1], color="tab:orange", lw=0.8, label="vehicle path")
    axes[1].legend(loc="lower right", fontsize=8)
    FIGURES.mkdir(parents=True, exist_ok=True)
    figure.savefig(FIGURES / "carpark.png", dpi=80)

    keys = ["roc_auc", "average_precision", "brier", "log_loss", "ece", "recall_at_065",
            "false_positive_rate_at_065", "std_error_spearman"]
    lines = ["| pipeline | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for name, (_, rec) in maps.items():
        lines.append(f"| {name} | " + " | ".join(f"{rec['metrics'][k]:.3f}" for k in keys) + " |")
    return "\n".join(lines)


def oxford() -> None:
    if not OXFORD.exists():
        print(f"skipped the Oxford figure: {OXFORD} not found", file=sys.stderr)
        return
    occupancy_map, record = run(RECOMMENDED, [f"source.path={OXFORD}"])
    street, _ = run(RECOMMENDED, [f"source.path={OXFORD}", "grid.resolution_m=0.25", "grid.size_m=[110, 90]",
                                  "grid.origin_m=[-40, -45]"])
    scans = list(radarmap.create("source", {"type": "oxford", "path": str(OXFORD)}))
    figure = Figure(figsize=(16, 5.6), layout="constrained")
    FigureCanvasAgg(figure)
    whole, zoom, overlay = figure.subplots(1, 3)
    panel(whole, occupancy_map.mean, occupancy_map, "11 scans, 163 m around the car (0.5 m cells)")
    image = panel(zoom, street.mean, street, "the street (0.25 m cells); the car drives 20 m along +x")
    figure.colorbar(image, ax=zoom, label="P(occupied)", shrink=0.8)
    for index, colour in [(0, "tab:red"), (5, "tab:green"), (10, "tab:blue")]:
        scan = scans[index]
        points = bin_positions(scan, 10.0 * np.log10(scan.power) > 30.0)
        overlay.scatter(points[:, 0], points[:, 1], s=0.2, c=colour, label=f"scan {index}")
    overlay.set_xlim(-40, 70)
    overlay.set_ylim(-45, 45)
    overlay.set_aspect("equal")
    overlay.set_title("returns above 30 dB of scans 0, 5, 10 in the map frame", fontsize=10)
    overlay.legend(loc="lower right", markerscale=20, fontsize=8)
    overlay.set_xlabel("x (m)")
    figure.suptitle("Oxford Radar RobotCar, 2019-01-10-14-36-48 (CC BY-NC-SA 4.0, Barnes et al., ICRA 2020): "
                    "configs/recommended.yaml", fontsize=10)
    figure.savefig(FIGURES / "oxford.png", dpi=80)
    print(f"oxford: {record['scans']['processed']} scans, {record['scans_per_second']} scans/s", file=sys.stderr)


if __name__ == "__main__":
    print(carpark())
    oxford()
