"""The recommended pipeline's own passes on a real Oxford scan, beside the numpy (or former)
versions they replaced, in the same process.

    python bench/recommended.py [--repeats 7] [--scan 6]

Runs ``configs/recommended.yaml`` on the real Oxford scans in ../shared/data/real up to scan
``--scan`` (so that the contexts' rates have been learned; the script stops with a message where
the scans are absent), then times with 1 and 2 threads (median of ``--repeats``):

- the projection's false-alarm terms (``log(1 - theta_fa)`` and its sensitivity): a code per bin
  into tables with one entry per distinct pair of rate and spread, against numpy per bin;
- the count of each context's bins in cells the map believes empty, against the numpy count
  (``tests/reference/likelihoods.py``);
- Beta draws of the clear context's ``theta_fa`` with Marsaglia and Tsang's squeeze, against the
  same draws without it (``tests/reference/particles.py``), nanoseconds a draw on one thread;
- the particle filter's update (100 particles) of the scan's cells, every ``theta_fa`` uncertain.

Then the whole pipeline (the moment filter) over the 11 scans: scans per second, ms per stage.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from baselines import OXFORD, THREADS, median_ms, oxford_scan_arguments, per_thread, print_rows

import radarmap
from radarmap.pipeline import build_pipeline
from radarmap.projection import FA_MAX, _false_alarm_codes, _squeeze, project_to_grid
from radarmap_plugins.filters.streams import draws
from radarmap_plugins.likelihoods.contexts import context_of_bins, count_false_alarms

REPO = Path(__file__).resolve().parents[1]
SOURCE = f"source.path={OXFORD}"
N_DRAWS = 1_000_000


def pass_rows(scan_index: int, repeats: int) -> list[tuple[str, list[float], str, float]]:
    sys.path.insert(0, str(REPO / "tests"))
    from reference.likelihoods import count_false_alarms_reference
    from reference.particles import beta_draws_without_squeeze

    assembly = build_pipeline(radarmap.read_config("recommended", [SOURCE, "output.exporters=[]"]),
                              output_dir=Path("/tmp/radarmap-bench"))
    p = assembly.pipeline
    steps = p.steps()
    for _ in range(scan_index + 1):
        step = next(steps)
    shape = step.scan.power.shape
    lik, params = step.likelihoods, p.likelihood.params
    theta_fa, theta_fa_std = _squeeze(lik.theta_fa, shape), _squeeze(lik.theta_fa_std, shape)

    def per_bin():
        log_keep = np.log1p(-np.minimum(theta_fa, FA_MAX))
        return log_keep, theta_fa_std / np.exp(log_keep)

    rows = [("false-alarm terms, codes into per-pair tables",
             per_thread(lambda: _false_alarm_codes(theta_fa, theta_fa_std), repeats),
             "numpy per bin", median_ms(per_bin, repeats))]

    power = p.noise_model.whiten(step.scan.power, step.scan.ranges_m)
    codes = context_of_bins(power, step.detections.noise_estimate, step.detections.mask, params.near_bins,
                            10.0 ** (params.context_snr_db / 10.0))
    prior_mean = p.filter.mean_at(step.measurements.cells)
    arguments = (step.measurements.of_bin, prior_mean, step.detections.mask, codes, params.empty_below)
    rows.append(("count of false alarms by context", per_thread(lambda: count_false_alarms(
        np.zeros(3), np.zeros(3), *arguments), repeats), "numpy count", median_ms(
        lambda: count_false_alarms_reference(np.zeros(3), np.zeros(3), *arguments), repeats)))

    mean, std = float(theta_fa.min()), float(theta_fa_std.reshape(-1)[np.argmin(theta_fa)])
    common = mean * (1.0 - mean) / std**2 - 1.0
    a, b = mean * common, (1.0 - mean) * common
    key = np.uint64(12345)
    with_squeeze = median_ms(lambda: draws(2, key, 0, N_DRAWS, a, b), repeats) * 1e6 / N_DRAWS
    without = median_ms(lambda: beta_draws_without_squeeze(key, 0, N_DRAWS, a, b), repeats) * 1e6 / N_DRAWS
    rows.append((f"a Beta draw (a = {a:.3g}, b = {b:.3g}), ns", [with_squeeze, None], "without the squeeze", without))

    particle = build_pipeline(radarmap.read_config("recommended", [SOURCE, "output.exporters=[]",
                                                                   "filter={type: particle, n_particles: 100}"]),
                              output_dir=Path("/tmp/radarmap-bench")).pipeline
    cells = project_to_grid(step.scan, step.detections, step.likelihoods, particle.store)
    rows.append((f"particle (100) update of {len(cells)} cells, uncertain theta_fa",
                 per_thread(lambda: particle.filter.update(cells), max(3, repeats // 2)), "", None))
    return rows


def main() -> None:
    args = oxford_scan_arguments("recommended.py", __doc__.splitlines()[0], 6)
    rows = pass_rows(args.scan, args.repeats)
    print(f"real Oxford scan {args.scan} (400 x 3768), configs/recommended.yaml, median of {args.repeats} runs\n")
    print_rows("pass", rows)
    for threads in THREADS:
        report = radarmap.run("recommended", overrides=[SOURCE, f"threads={threads}", "output.exporters=[]"],
                              out=Path("/tmp/radarmap-bench") / "recommended")
        stages = ", ".join(f"{k} {v:.0f}" for k, v in report.record["timings_ms_per_scan"].items() if v >= 0.5)
        print(f"\nwhole pipeline, {threads} thread(s): {report.record['scans_per_second']:.2f} scans/s "
              f"(11 scans; ms a scan: {stages})")


if __name__ == "__main__":
    main()
