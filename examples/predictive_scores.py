"""The next-scan predictive score of every filter and likelihood mode on the real scans.

    python examples/predictive_scores.py [--out out/predictive]

Maps the 11 Oxford scans (the dataset's poses) and the 18 RADIATE scans (cfear's poses: the
sample has none) with OS-CFAR (Pfa 1e-6; the recommended mode with its own detector) and
Swerling I likelihoods in each mode, with each filter, and prints the README's table: per log,
the predictive score under the run's own likelihoods and under the common reference model
(method.md 12, :mod:`radarmap.predictive`).
The scans are read from ../shared/data/real (their licences keep them out of the repository);
a log that is absent is left out.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import radarmap

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
LOGS = {
    "Oxford (11 scans)": ("oxford", REAL / "oxford-radar-robotcar-tiny", []),
    "RADIATE (18 scans)": ("radiate", REAL / "radiate-tiny-foggy", ["odometry.type=cfear"]),
}
RECOMMENDED = radarmap.read_config("recommended").data
DETECTOR = ["detector.type=os", "detector.pfa=1e-6", "detector.n_train=20", "detector.n_guard=2",
            "likelihood.type=swerling1"]
MODES = {
    "paper": ["likelihood.non_detection=paper"],
    "snr_prior, learned prior": ["likelihood.non_detection=snr_prior", "likelihood.shadow_snr_db=null"],
    "snr_prior, learned prior, 15 dB shadow": ["likelihood.non_detection=snr_prior", "likelihood.shadow_snr_db=15"],
    "paper, false alarms by context, peaks": ["likelihood.non_detection=paper", "likelihood.pfa_uncertainty=0.5",
                                              "likelihood.adapt_pfa=true", "likelihood.pfa_contexts=true",
                                              "likelihood.spread=peaks"],
    # the detector and likelihoods of configs/recommended.yaml, as they are written there
    "recommended (configs/recommended.yaml)": [
        f"{key}=" + json.dumps(RECOMMENDED[key]) for key in ("detector", "likelihood")],
}
FILTERS = {"moment": ["filter={type: moment}"], "particle (100)": ["filter={type: particle, n_particles: 100}"],
           "binary_bayes": ["filter={type: binary_bayes}"], "evidential": ["filter={type: evidential}"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/predictive"))
    parser.add_argument("--modes", nargs="+", choices=list(MODES), default=list(MODES), metavar="MODE",
                        help="the likelihood modes to run (default: all): " + "; ".join(MODES))
    args = parser.parse_args()
    header = ("| log | likelihoods | filter | own: log-likelihood per bin | own: ROC AUC "
              "| reference: log-likelihood per bin | reference: ROC AUC |")
    rows = [header, "|---|---|---|---|---|---|---|"]
    for log, (config, path, extra) in LOGS.items():
        if not path.is_dir():
            print(f"{log}: {path} is absent; left out")
            continue
        for mode in args.modes:
            mode_keys = MODES[mode]
            for name, filter_keys in FILTERS.items():
                out = args.out / config / "".join(c if c.isalnum() else "_" for c in f"{mode}-{name}")
                report = radarmap.run(config, overrides=[f"source.path={path}", *extra, *DETECTOR, *mode_keys,
                                                         *filter_keys, "output.exporters=[]"], out=out)
                score = report.record["predictive_score"]
                own, reference = score["own"], score["reference"]
                rows.append(f"| {log} | {mode} | {name} | {own['log_likelihood_per_bin']:.4f} | {own['roc_auc']:.3f} "
                            f"| {reference['log_likelihood_per_bin']:.4f} | {reference['roc_auc']:.3f} |")
                print(rows[-1], flush=True)
    print()
    print("\n".join(rows))


if __name__ == "__main__":
    main()
