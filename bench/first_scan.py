"""How long a fresh process takes to map its first scan (issue 12: within 2 s of start).

    python bench/first_scan.py [--runs 5]

Starts a new Python process ``--runs`` times, one after another, each running the issue's
pipeline (bench/stages.py's: OS-CFAR, Swerling I with misses at a learned prior, the moment
filter, a growing 0.5 m grid) on the real Oxford scans in ../shared/data/real, as ``radarmap
run`` does: the interpreter's start, importing radarmap, numba and the plugins, building the
pipeline, reading, detecting, estimating, projecting and updating the map with the first scan.
Numba's compiled kernels come from its cache on disk; a first run after installing (or after
a change to a kernel) compiles them, and is left out. Prints each run's seconds from the
process's start to the end of its first scan's filter update, and their median.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

from baselines import OXFORD
from stages import PIPELINE

CHILD = """
import sys, time
import radarmap

class FirstScan:
    def run_started(self, info):
        self.done = False

    def scan_done(self, step):
        if not self.done:
            print(time.time(), flush=True)
            self.done = True

    def run_finished(self, summary):
        pass

radarmap.run("oxford", overrides=sys.argv[1:], out="/tmp/radarmap-bench/first-scan", observers=[FirstScan()])
"""


def seconds_to_first_scan() -> float:
    started = time.time()
    result = subprocess.run([sys.executable, "-c", CHILD, *PIPELINE, "source.max_scans=1"], capture_output=True,
                            text=True, check=True)
    return float(result.stdout.split()[0]) - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    if not OXFORD.is_dir():
        raise SystemExit(f"bench/first_scan.py: the real Oxford scans are not in {OXFORD}")
    seconds_to_first_scan()                     # numba's cache filled, files in the page cache
    times = [seconds_to_first_scan() for _ in range(args.runs)]
    print("seconds from a process's start to the end of its first scan: "
          + ", ".join(f"{t:.2f}" for t in times) + f"; median {statistics.median(times):.2f}")


if __name__ == "__main__":
    main()
