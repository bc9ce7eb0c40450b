"""The 2.67 km town drive, mapped as it goes: memory against the area seen, speed, the map.

    python examples/town.py [--out DIR] [--filters moment,particle] [--max-scans N] [--reuse]

Runs configs/town.yaml once per filter (the moment filter, and the particle filter with
N = 100), each in a process of its own so that its peak resident memory is its own. Every scan
it records the area observed so far, the blocks allocated, the bytes of map state and the
process's resident memory (``--reuse`` keeps the runs already in DIR). Writes, per filter, DIR/<filter>/ (the run folder) and
DIR/<filter>/trace.json, then docs/figures/town_memory.png (resident memory against the area
seen, with the baseline plus the map's state) and docs/figures/town_map.png (the moment
filter's map of the whole town), and prints a table for the README.

The baseline is the process's resident memory once the pipeline is built and the first scan
is mapped (imports, compiled kernels, one scan's temporaries and a first small map).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "town.yaml"
FILTERS = {"moment": ["filter.type=moment"],
           "particle": ["filter.type=particle", "filter.n_particles=100"]}


class Trace:
    """An observer: per scan, the area observed, the map's blocks and state, resident memory."""

    name = "trace"

    def __init__(self, pipeline) -> None:
        self.pipeline = pipeline
        self.rows: list[dict] = []

    def run_started(self, info) -> None:
        pass

    def scan_done(self, step) -> None:
        from radarmap.grid import resident_bytes

        store = self.pipeline.store
        observed = int(np.count_nonzero(self.pipeline.filter.cells.observations))
        self.rows.append({"scan": step.scan.index, "observed_m2": observed * store.spec.resolution_m ** 2,
                          "cells_observed": observed, "blocks": store.n_blocks, "cells_allocated": store.n_cells,
                          "state_bytes": store.state_bytes(), "resident_bytes": resident_bytes()})

    def run_finished(self, summary) -> None:
        pass


def run_one(name: str, out: Path, max_scans: int | None) -> dict:
    """Map the town with one filter in this process; write its run folder and trace.json."""
    import radarmap
    from radarmap.grid import peak_resident_bytes
    from radarmap.pipeline import build_pipeline
    from radarmap.run import execute

    overrides = [*FILTERS[name], *([f"source.max_scans={max_scans}"] if max_scans else [])]
    config = radarmap.read_config(CONFIG, overrides)
    assembly = build_pipeline(config, output_dir=out)
    trace = Trace(assembly.pipeline)
    assembly.pipeline.observers.append(trace)
    report = execute(assembly, config=config, config_file=str(CONFIG))
    result = {"filter": name, "trace": trace.rows, "record": report.record,
              "peak_resident_bytes_mapping": report.record["memory"]["peak_resident_bytes_mapping"],
              "peak_resident_bytes": peak_resident_bytes()}
    (out / "trace.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def memory_figure(results: dict[str, dict], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(7.5, 4.2), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    for (name, result), colour in zip(results.items(), ("tab:blue", "tab:red")):
        rows = result["trace"]
        area_km2 = np.array([r["observed_m2"] for r in rows]) / 1e6
        resident = np.array([r["resident_bytes"] for r in rows]) / 2**20
        state = np.array([r["state_bytes"] for r in rows]) / 2**20
        baseline = resident[0] - state[0]
        axes.plot(area_km2, resident, color=colour, label=f"{name}: resident memory")
        axes.plot(area_km2, baseline + state, color=colour, linestyle="--",
                  label=f"{name}: baseline {baseline:.0f} MiB + map state")
        axes.axhline(result["peak_resident_bytes"] / 2**20, color=colour, linestyle=":", linewidth=0.8)
    axes.set_xlabel("area observed (km²)")
    axes.set_ylabel("MiB")
    axes.set_title("The town drive (2.67 km, 0.5 m cells): memory grows with the area seen; "
                   "dotted: the run's peak", fontsize=9)
    axes.legend(fontsize=8)
    axes.grid(True, alpha=0.3)
    figure.savefig(path, dpi=110)


def table(results: dict[str, dict]) -> str:
    lines = ["| filter | scans | scans/s | area observed | blocks | map state | state per observed cell | "
             "baseline | peak while mapping | peak of the run | while mapping / (baseline + state) | "
             "run / (baseline + state) |", "|---" * 12 + "|"]
    for name, result in results.items():
        record, rows = result["record"], result["trace"]
        final = rows[-1]
        baseline = rows[0]["resident_bytes"] - rows[0]["state_bytes"]
        expected = baseline + final["state_bytes"]
        mapping, peak = result["peak_resident_bytes_mapping"], result["peak_resident_bytes"]
        lines.append(
            f"| {name} | {record['scans']['processed']} | {record['scans_per_second']:.2f} | "
            f"{final['observed_m2'] / 1e6:.3f} km² | {final['blocks']} | {final['state_bytes'] / 2**20:.0f} MiB | "
            f"{final['state_bytes'] / final['cells_observed']:.0f} B | {baseline / 2**20:.0f} MiB | "
            f"{mapping / 2**20:.0f} MiB | {peak / 2**20:.0f} MiB | {mapping / expected:.2f} | {peak / expected:.2f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/radarmap-town"))
    parser.add_argument("--filters", default=",".join(FILTERS))
    parser.add_argument("--max-scans", type=int, default=None)
    parser.add_argument("--reuse", action="store_true", help="keep the runs whose trace.json is in DIR")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        run_one(args.one, args.out / args.one, args.max_scans)
        return
    results = {}
    for name in args.filters.split(","):
        command = [sys.executable, __file__, "--one", name, "--out", str(args.out)]
        if args.max_scans:
            command += ["--max-scans", str(args.max_scans)]
        if not (args.reuse and (args.out / name / "trace.json").is_file()):
            subprocess.run(command, check=True)
        results[name] = json.loads((args.out / name / "trace.json").read_text())
    figures = REPO / "docs" / "figures"
    memory_figure(results, figures / "town_memory.png")
    if "moment" in results:
        shutil.copyfile(args.out / "moment" / "map_mean.png", figures / "town_map.png")
    print(table(results))


if __name__ == "__main__":
    main()
