"""The paper's experiment 2 on the simulated car park: every filter against the ground truth.

    python examples/experiment2.py [--cache DIR]

Runs configs/experiment2.yaml (OS-CFAR with the paper's settings, 198 scans) with each filter and
likelihood variant below, scores every map (method.md section 7), and draws
docs/figures/experiment2_maps.png (mean and variance per variant) and
docs/figures/experiment2_section.png (a cross-section with 2-sigma bounds). Maps are cached in
DIR (default /tmp/radarmap-experiment2) so that figures can be redrawn without rerunning.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import radarmap
from radarmap.mapio import read_map_npz
from radarmap.pipeline import build_pipeline

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "experiment2.yaml"
CLASSICAL = ["likelihood.type=constant", "filter.type=binary_bayes"]

#: label -> overrides of configs/experiment2.yaml
VARIANTS = {
    "log-odds, constant 0.7/0.4, OctoMap clamps (classical)": CLASSICAL,
    "log-odds, constant 0.7/0.4, no clamps": CLASSICAL + ["filter.clamp_min=null", "filter.clamp_max=null"],
    "log-odds, swerling1": ["filter.type=binary_bayes", "filter.clamp_min=null", "filter.clamp_max=null"],
    "particle, swerling1 (paper)": [],
    "particle, swerling1, misses at a 30 dB target prior": [
        "likelihood.non_detection=snr_prior", "likelihood.prior_snr_db=30", "likelihood.shadow_snr_db=null"],
    "particle, swerling1, misses at the scan's detections' SNR, shadowed": ["likelihood.non_detection=snr_prior"],
    "moment, swerling1 (paper)": ["filter.type=moment"],
    "evidential, swerling1 (paper)": ["filter.type=evidential"],
}
METRICS = ["roc_auc", "average_precision", "brier", "log_loss", "ece", "recall_at_065", "false_positive_rate_at_065",
           "std_error_spearman"]
SECTION_X_M = 40.0


def slug(label: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in label).strip("_")[:60]


def run_variant(label: str, cache: Path) -> tuple[dict, Path]:
    folder = cache / slug(label)
    record = folder / "run.json"
    if not record.is_file():
        radarmap.run(CONFIG, overrides=VARIANTS[label], out=folder)
    return json.loads(record.read_text()), folder / "map.npz"


def maps_figure(results: dict, path: Path) -> None:
    figure = Figure(figsize=(13, 3.0 * len(results)), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(len(results), 2)
    for row, (label, (record, map_path)) in enumerate(results.items()):
        occupancy = read_map_npz(map_path)
        for col, (layer, cmap, vmax) in enumerate([(occupancy.mean, "gray_r", 1.0),
                                                    (occupancy.variance, "magma", None)]):
            ax = axes[row, col]
            shown = np.ma.masked_where(occupancy.observations == 0, layer)
            image = ax.imshow(shown, origin="lower", extent=occupancy.spec.extent_m(), interpolation="nearest",
                              cmap=matplotlib.colormaps[cmap].with_extremes(bad="#b0b0b0"), vmin=0.0,
                              vmax=vmax if vmax is not None else max(float(layer.max()), 1e-9))
            title = f"{label}: mean (AUC {record['metrics']['roc_auc']:.3f})" if col == 0 else "variance"
            ax.set_title(title, fontsize=8)
            ax.tick_params(labelsize=7)
            figure.colorbar(image, ax=ax, shrink=0.8)
    figure.savefig(path, dpi=70)


def section_figure(results: dict, truth, path: Path) -> None:
    figure = Figure(figsize=(11, 4.5), layout="constrained")
    FigureCanvasAgg(figure)
    ax = figure.subplots()
    for label, colour in [("particle, swerling1 (paper)", "tab:blue"),
                          ("particle, swerling1, misses at a 30 dB target prior", "tab:green"),
                          ("log-odds, constant 0.7/0.4, OctoMap clamps (classical)", "tab:red")]:
        occupancy = read_map_npz(results[label][1])
        spec = occupancy.spec
        column = int((SECTION_X_M - spec.origin_m[0]) / spec.resolution_m)
        y = spec.cell_centres()[1]
        mean, std = occupancy.mean[:, column], np.sqrt(occupancy.variance[:, column])
        ax.plot(y, mean, color=colour, lw=1, label=label)
        if "particle" in label:
            ax.fill_between(y, np.clip(mean - 2 * std, 0, 1), np.clip(mean + 2 * std, 0, 1), color=colour, alpha=0.2)
    column = int((SECTION_X_M - truth.spec.origin_m[0]) / truth.spec.resolution_m)
    ax.fill_between(truth.spec.cell_centres()[1], 0, truth.occupied[:, column].astype(float), color="0.85", step="mid",
                    label="occupied in truth")
    ax.set_xlabel(f"y (m) along x = {SECTION_X_M:.0f} m: trees, the path, two car rows with a lamp post between, "
                  "the path, the north wall")
    ax.set_ylabel("P(occupied), particle filters +- 2 sigma")
    ax.legend(fontsize=8, loc="upper left")
    figure.savefig(path, dpi=80)


def main(cache: Path) -> str:
    cache.mkdir(parents=True, exist_ok=True)
    results = {label: run_variant(label, cache) for label in VARIANTS}
    figures = REPO / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    maps_figure(results, figures / "experiment2_maps.png")
    pipeline = build_pipeline(radarmap.read_config(CONFIG), output_dir=tempfile.gettempdir()).pipeline
    truth = pipeline.source.ground_truth(pipeline.grid)
    section_figure(results, truth, figures / "experiment2_section.png")
    lines = ["| filter and likelihoods | " + " | ".join(METRICS) + " | filter ms per scan |",
             "|---" * (len(METRICS) + 2) + "|"]
    for label, (record, _) in results.items():
        values = [record["metrics"][k] for k in METRICS]
        cells = [f"{v:.3f}" if v is not None else "n/a" for v in values]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {record['timings_ms_per_scan']['filter']:.0f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "radarmap-experiment2")
    print(main(parser.parse_args().cache))
