"""The paper's experiment 1 (its Figs. 2 and 5 to 9): one bearing, five iterations.

    python examples/experiment1.py

Runs configs/experiment1.yaml scan by scan and draws docs/figures/experiment1.png: the power
spectrum with the OS-CFAR threshold, samples of the measurement likelihood of every bin, and
the posterior occupancy samples with their variance after one and after five iterations.
Prints the posterior at the targets, the multipath reflection and near range.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import radarmap
from radarmap.pipeline import build_pipeline
from radarmap_plugins.filters.particle_kernels import draw_likelihoods

REPO = Path(__file__).resolve().parents[1]
SAMPLES_SHOWN = 20
PLACES = {"near range (5 m)": 5.0, "post (47 m)": 47.1, "multipath (94 m)": 94.1, "wall (135 m)": 135.1}


def main() -> list[tuple[str, int, float, float]]:
    assembly = build_pipeline(radarmap.read_config(REPO / "configs" / "experiment1.yaml"), output_dir="/tmp")
    pipeline = assembly.pipeline
    cells = np.arange(pipeline.store.n_cells)
    ranges = (cells + 0.5) * pipeline.grid.resolution_m
    snapshots, first = {}, None
    for step in pipeline.steps():
        if first is None:
            first = step
        index = step.scan.index + 1
        if index in (1, 5):
            particles, weights = pipeline.filter.particles_of(cells)
            result = pipeline.filter.map()
            snapshots[index] = (particles, result.mean.ravel(), result.variance.ravel())

    rng = np.random.default_rng(0)
    lik, det = first.likelihoods, first.detections
    theta_d = np.broadcast_to(lik.theta_d, det.mask.shape)[0]
    td, _ = draw_likelihoods(theta_d, np.broadcast_to(lik.theta_d_std, det.mask.shape)[0],
                             np.broadcast_to(lik.theta_fa, det.mask.shape)[0],
                             np.broadcast_to(lik.theta_fa_std, det.mask.shape)[0], SAMPLES_SHOWN, rng)
    hit = det.mask[0]
    l1 = np.where(hit[:, None], td, 1.0 - td)

    figure = Figure(figsize=(12, 13), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(6, 1, sharex=True)
    power_db = 10 * np.log10(first.scan.power[0])
    axes[0].plot(ranges, power_db, lw=0.6, color="0.3", label="power")
    axes[0].plot(ranges, 10 * np.log10(det.threshold[0]), lw=0.8, color="tab:red", label="OS-CFAR threshold")
    axes[0].plot(ranges[hit], power_db[hit], "v", color="tab:red", ms=4, label="detections")
    axes[0].set_ylabel("power (dB)")
    axes[0].set_title("scan 1: the simulated spectrum (post at 47 m, its ghost at 94 m, wall at 135 m, leakage near 0)",
                      fontsize=9)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[1].plot(np.repeat(ranges, SAMPLES_SHOWN), l1.ravel(), ".", ms=1, color="tab:blue")
    axes[1].plot(ranges, theta_d, "--", lw=0.8, color="k", label="mean P_d of every bin")
    axes[1].set_ylabel("likelihood samples")
    axes[1].set_title("measurement likelihood samples: p(z = D | m) where detected, p(z = not D | m) elsewhere",
                      fontsize=9)
    axes[1].legend(fontsize=7, loc="center right")
    for row, index in ((2, 1), (4, 5)):
        particles, mean, variance = snapshots[index]
        shown = particles[:, :SAMPLES_SHOWN]
        axes[row].plot(np.repeat(ranges, shown.shape[1]), shown.ravel(), ".", ms=1, color="tab:green")
        axes[row].plot(ranges, mean, "--", lw=0.8, color="k", label="mean")
        axes[row].set_ylabel("P(occupied)")
        axes[row].set_title(f"posterior occupancy samples after {index} iteration{'s' if index > 1 else ''}", fontsize=9)
        axes[row].legend(fontsize=7, loc="center right")
        axes[row + 1].plot(ranges, variance, lw=0.8, color="tab:purple")
        axes[row + 1].set_ylabel("variance")
        axes[row + 1].set_title(f"variance of the posterior samples after {index} iteration{'s' if index > 1 else ''}",
                                fontsize=9)
    axes[-1].set_xlabel("range (m)")
    (REPO / "docs" / "figures").mkdir(parents=True, exist_ok=True)
    figure.savefig(REPO / "docs" / "figures" / "experiment1.png", dpi=80)

    rows = []
    for label, range_m in PLACES.items():
        cell = int(range_m / pipeline.grid.resolution_m)
        for index, (_, mean, variance) in snapshots.items():
            rows.append((label, index, float(mean[cell]), float(variance[cell])))
    return rows


if __name__ == "__main__":
    print("| place | after iterations | mean | variance |")
    print("|---|---|---|---|")
    for label, index, mean, variance in main():
        print(f"| {label} | {index} | {mean:.3f} | {variance:.4f} |")
