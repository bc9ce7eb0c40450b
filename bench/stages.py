"""Every stage of the pipeline on one full-size real scan, on one core and on two, beside its
whole-array numpy baseline in the same process (issue 12's table).

    python bench/stages.py [--repeats 7] [--scan 0]

Reads scan ``--scan`` of the real Oxford scans in ../shared/data/real (400 x 3768 8-bit
counts; the script stops with a message where they are absent). The pipeline is the issue's:
OS-CFAR (N = 40, 2 guard, rank 30, Pfa 1e-6), Swerling I likelihoods with misses at a learned
prior, a growing 0.5 m grid. Prints, per stage, the median milliseconds with 1 and 2 threads
and the baseline's, then the whole pipeline over the 11 scans (moment and particle filters).

Baselines: ``sliding_window_view`` + ``np.partition`` (OS) and ``scipy.ndimage.correlate1d``
(CA, a mean only: less work than the detectors do); the estimator's whole-array path
(``pd_curve: direct``); the projection's two passes by whole-array numpy
(``tests/reference/projection.py``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from baselines import (N_GUARD, N_TRAIN, OXFORD, RANK, THREADS, correlate_ca, median_ms, oxford_scan_arguments,
                       partition_os, per_thread, print_rows)

import radarmap
from radarmap.grid import BlockStore
from radarmap.pipeline import build_pipeline
from radarmap.projection import _BinValues, _cells_crossed_by_beams, _cells_of_bin_centres, _Window, project_to_grid

REPO = Path(__file__).resolve().parents[1]
PIPELINE = ["detector.type=os", "detector.pfa=1e-6", f"detector.rank={RANK}", "likelihood.type=swerling1",
            "likelihood.non_detection=snr_prior", "filter.type=moment", "output.exporters=[]",
            f"source.path={OXFORD}"]


def stage_rows(scan_index: int, repeats: int) -> list[tuple[str, list[float], str, float | None]]:
    sys.path.insert(0, str(REPO / "tests"))
    from reference.projection import cells_crossed_by_beams_reference, cells_of_bin_centres_reference

    assembly = build_pipeline(radarmap.read_config("oxford", PIPELINE), output_dir=Path("/tmp/radarmap-bench"))
    p = assembly.pipeline
    scans = iter(p.source)
    for _ in range(scan_index + 1):
        scan = next(scans)
    power = p.noise_model.whiten(scan.power, scan.ranges_m)
    rows: list[tuple[str, list[float], str, float | None]] = []
    partition = median_ms(lambda: partition_os(power), max(3, repeats // 2))
    correlate = median_ms(lambda: correlate_ca(power), repeats)
    for name in ("os", "ca", "go", "so"):
        params = {"type": name, "pfa": 1e-6, "n_train": N_TRAIN, "n_guard": N_GUARD,
                  **({"rank": RANK} if name == "os" else {})}
        detector = radarmap.create("detector", params)
        baseline = ("sliding_window_view + partition", partition) if name == "os" else ("correlate1d mean", correlate)
        rows.append((f"`{name}` detect", per_thread(lambda d=detector: d.detect(power), repeats), *baseline))
    detections = p.detector.detect(power)
    direct = radarmap.create("likelihood", {**assembly.effective_config["likelihood"], "pd_curve": "direct"})
    rows.append(("swerling1 likelihoods (OS)", per_thread(lambda: p.likelihood.estimate(power, detections, p.detector),
                                                          repeats),
                 "the same, Pd by the formula per bin",
                 median_ms(lambda: direct.estimate(power, detections, p.detector), max(3, repeats // 2))))
    likelihoods = p.likelihood.estimate(power, detections, p.detector)
    for resolution_m in (0.5, 0.25):
        store = BlockStore(radarmap.GridSpec(resolution_m=resolution_m))
        project_to_grid(scan, detections, likelihoods, store)           # the blocks, allocated once
        poses = scan.poses_per_azimuth()
        window = _Window.of(scan, poses, store)
        bins = _BinValues(scan.power.shape, detections, likelihoods)
        rows.append((f"projection, {resolution_m} m",
                     per_thread(lambda s=store: project_to_grid(scan, detections, likelihoods, s), repeats), "", None))
        rows.append((f"  its bin-centre pass, {resolution_m} m",
                     per_thread(lambda: _cells_of_bin_centres(scan, poses, bins, window), repeats),
                     "whole-array numpy pass",
                     median_ms(lambda: cells_of_bin_centres_reference(scan, poses, bins, window), repeats)))
        counts = _cells_of_bin_centres(scan, poses, bins, window)[1]
        rows.append((f"  its crossed-cell pass, {resolution_m} m",
                     per_thread(lambda c=counts: _cells_crossed_by_beams(scan, poses, c, bins, window), repeats),
                     "whole-array numpy pass",
                     median_ms(lambda c=counts: cells_crossed_by_beams_reference(scan, poses, c, bins, window),
                               max(3, repeats // 2))))
    for name, section in (("moment", "{type: moment}"), ("binary_bayes", "{type: binary_bayes}"),
                          ("particle (100, paired)", "{type: particle, n_particles: 100}")):
        q = build_pipeline(radarmap.read_config("oxford", [*PIPELINE, f"filter={section}"]),
                           output_dir=Path("/tmp/radarmap-bench")).pipeline
        measurements = project_to_grid(scan, detections, likelihoods, q.store)
        rows.append((f"{name} update of {len(measurements)} cells",
                     per_thread(lambda q=q, m=measurements: q.filter.update(m), max(3, repeats // 2)), "", None))
    return rows


def pipeline_rates() -> list[tuple[str, list[float]]]:
    rows = []
    for name, extra in (("moment", []), ("particle (100)", ["filter.type=particle", "filter.n_particles=100"])):
        rates = []
        for threads in THREADS:
            report = radarmap.run("oxford", overrides=[*PIPELINE, *extra, f"threads={threads}"],
                                  out=Path("/tmp/radarmap-bench") / name.split()[0])
            rates.append(report.record["scans_per_second"])
        rows.append((f"whole pipeline, {name}, scans/s (11 scans)", rates))
    return rows


def main() -> None:
    args = oxford_scan_arguments("stages.py", __doc__.splitlines()[0], 0)
    rows = stage_rows(args.scan, args.repeats)
    print(f"one real Oxford scan (400 x 3768), median of {args.repeats} runs, numba threads {THREADS}\n")
    print_rows("stage", rows)
    for name, (one, two) in pipeline_rates():
        print(f"| {name} | {one:.2f} | {two:.2f} | | | |")


if __name__ == "__main__":
    main()
