"""How far real false-alarm rates depart from the design (the paper's section VI-A question).

The region: the bins between 120 m and 160 m of the azimuths whose far range holds no
structure, i.e. whose 99.9th percentile there stays below 20 dB (power 100, far above the
noise's own tail, about 12 dB) in every one of the 11 real Oxford scans. The rule excludes
buildings, the road ahead and behind, and the azimuths of interference streaks. In that region
the script measures the rate at which each detector declares targets, against its design Pfa,
with the exponential model (power as it is) and with a Weibull model whose shape is fitted on
every scan's region; it reports each noise model's fit and draws the region's histogram.
Run from the repository root:

    python examples/real_pfa.py [path/to/oxford-radar-robotcar-tiny]

Prints two markdown tables and writes docs/figures/oxford_far_range.png.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import radarmap

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO.parent / "shared" / "data" / "real" / "oxford-radar-robotcar-tiny"
NEAR_M, FAR_M = 120.0, 160.0
STRUCTURE_DB = 20.0
DESIGN = (1e-3, 1e-5)
DETECTORS = ("fixed", "ca", "os", "go", "so")


def far_bins(scan: radarmap.Scan) -> np.ndarray:
    """Range bins of the region, shape (n_bins,)."""
    return (scan.ranges_m >= NEAR_M) & (scan.ranges_m <= FAR_M)


def quiet_azimuths(scans: list[radarmap.Scan]) -> np.ndarray:
    """Azimuth rows without structure at far range in every scan, shape (n_azimuths,)."""
    peaks = np.stack([np.percentile(s.power[:, far_bins(s)], 99.9, axis=1) for s in scans])
    return np.all(10.0 * np.log10(peaks) < STRUCTURE_DB, axis=0)


def rates(scans: list[radarmap.Scan], rows: np.ndarray, noise: dict, pfa: float) -> tuple[dict[str, float], dict]:
    """Detection rate in the region, per detector, with the given noise model, and the model's report."""
    model = radarmap.create("noise_model", noise)
    bins = far_bins(scans[0])
    counts = dict.fromkeys(DETECTORS, 0)
    for scan in scans:
        power = model.whiten(scan.power, scan.ranges_m)
        for name in DETECTORS:
            mask = radarmap.create("detector", {"type": name, "pfa": pfa}).detect(power).mask
            counts[name] += int(mask[np.ix_(rows, bins)].sum())
    total = len(scans) * int(rows.sum()) * int(bins.sum())
    report = model.report() if hasattr(model, "report") else {}
    return {name: count / total for name, count in counts.items()}, report


def main(path: Path = DEFAULT) -> tuple[str, str]:
    scans = list(radarmap.create("source", {"type": "oxford", "path": str(path)}))
    rows = quiet_azimuths(scans)
    print(f"region: {rows.sum()} of {rows.size} azimuths, {far_bins(scans[0]).sum()} bins each, "
          f"{len(scans)} scans", file=sys.stderr)
    lines = ["| detector | noise model | " + " | ".join(f"rate at design Pfa {p:g}" for p in DESIGN) + " |",
             "|---" * (2 + len(DESIGN)) + "|"]
    weibull = {"type": "weibull", "shape": None, "fit_min_range_m": NEAR_M, "fit_max_range_m": FAR_M}
    models = (("exponential", {"type": "exponential"}), ("weibull", weibull))
    results = {(label, p): rates(scans, rows, noise, p) for label, noise in models for p in DESIGN}
    shape = results[("weibull", DESIGN[0])][1]["shape_fitted_mean"]
    labels = {"exponential": "exponential", "weibull": f"Weibull, shape fitted per scan (mean {shape:.2f})"}
    for name in DETECTORS:
        for label, _ in models:
            cells = []
            for p in DESIGN:
                rate = results[(label, p)][0][name]
                cells.append(f"{rate:.2g} ({rate / p:.2g} x)" if rate else "0")
            lines.append(f"| `{name}` | {labels[label]} | " + " | ".join(cells) + " |")
    detection_table = "\n".join(lines)

    values = np.concatenate([s.power[np.ix_(rows, far_bins(s))].ravel() for s in scans])
    fits = {
        "exponential (power)": radarmap.create("noise_model", "exponential").goodness_of_fit(values),
        "Rayleigh (envelope = sqrt(power))": radarmap.create("noise_model", "rayleigh").goodness_of_fit(np.sqrt(values)),
        "Weibull (power, shape fitted)": radarmap.create("noise_model", {"type": "weibull", "shape": None})
        .goodness_of_fit(values),
    }
    lines = ["| noise model | Kolmogorov-Smirnov distance | fitted |", "|---|---|---|"]
    for label, fit in fits.items():
        extra = f"shape {fit['shape']:.3f}" if "shape" in fit else f"mean power {values.mean():.3f}"
        lines.append(f"| {label} | {fit['ks']:.3f} | {extra} |")
    fit_table = "\n".join(lines)
    histogram(values)
    return detection_table, fit_table


def histogram(values: np.ndarray) -> None:
    """The region's values per sensor count (0.5 dB each), against each model's probability of
    falling in that count's interval of linear power."""
    counts = np.rint(20.0 * np.log10(values)).astype(int)
    observed = np.bincount(counts) / counts.size
    edges = 10.0 ** ((np.arange(observed.size + 1) - 0.5) / 20.0)
    edges[0] = 0.0
    figure = Figure(figsize=(9, 4.5), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots()
    shown = observed > 0
    axes.bar(np.flatnonzero(shown) * 0.5, observed[shown], width=0.45, color="#9ab",
             label=f"Oxford, {NEAR_M:.0f}-{FAR_M:.0f} m, quiet azimuths, 11 scans")
    for label, model in [("exponential", radarmap.create("noise_model", "exponential")),
                         ("Weibull", radarmap.create("noise_model", {"type": "weibull", "shape": None}))]:
        distribution = model.distribution(values)
        predicted = np.diff(distribution.cdf(edges))
        name = f"{label}, shape {distribution.args[0]:.2f}" if distribution.args else f"{label}, mean {distribution.mean():.2f}"
        axes.step(np.arange(observed.size) * 0.5, predicted, where="mid", label=name)
    axes.set_yscale("log")
    axes.set_ylim(1e-7, 1)
    axes.set_xlabel("power (dB above the sensor's 0 count)")
    axes.set_ylabel("fraction of bins per 0.5 dB count")
    axes.set_title("far-range power of the real Oxford scans against the fitted noise models", fontsize=10)
    axes.legend()
    (REPO / "docs" / "figures").mkdir(parents=True, exist_ok=True)
    figure.savefig(REPO / "docs" / "figures" / "oxford_far_range.png", dpi=80)


if __name__ == "__main__":
    for table in main(Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT):
        print(table, end="\n\n")
