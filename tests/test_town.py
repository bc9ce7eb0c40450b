"""The whole 2.67 km town drive on a growing map: memory in proportion to the area seen.

Each run is a process of its own, so that its peak resident memory is its own. The scans are
lighter than the town's defaults (100 azimuths, a fixed detector, 10 m between scans) so that
the drive takes about a minute; the route, the range and the map are the town's. The bound is
on the peak while mapping; laying the map out, scoring it against the ground truth and
exporting it add temporaries of their own, in proportion to the map too (examples/town.py
measures both, README "Maps that grow with the drive").
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.heavy]

LIGHT = ["source.n_azimuths=100", "source.speed_mps=40", "detector.type=fixed", "detector.pfa=1e-4",
         "likelihood.type=fixed_pd", "filter.type=moment", "output.exporters=[npz, png]"]
RUN = """
import json, sys, radarmap
report = radarmap.run("town", overrides=sys.argv[2:], out=sys.argv[1])
print(json.dumps(report.record))
"""


def run_town(out, *overrides: str) -> dict:
    process = subprocess.run([sys.executable, "-c", RUN, str(out), *LIGHT, *overrides], capture_output=True,
                             text=True, timeout=600)
    assert process.returncode == 0, process.stderr
    return json.loads(process.stdout.splitlines()[-1])


def test_the_town_drive_takes_memory_in_proportion_to_the_area_seen(tmp_path):
    # the baseline: the same run stopped after three scans (imports, compiled kernels, one
    # scan's temporaries, a first small map)
    baseline = run_town(tmp_path / "baseline", "source.max_scans=3")
    whole = run_town(tmp_path / "whole")
    storage = whole["map"]["storage"]
    assert whole["scans"]["processed"] == 267 and whole["bins_outside_grid"] == 0
    observed_m2 = whole["map"]["cells_observed"] * whole["map"]["resolution_m"] ** 2
    assert observed_m2 > 0.3e6             # more than the 700 m x 390 m between the outer streets
    # the moment filter's state: 44 bytes a cell (five float64 sums and a count)
    per_cell = 5 * 8 + 4
    touched = per_cell * whole["map"]["cells_observed"]
    before, after = baseline["memory"], whole["memory"]
    growth = after["peak_resident_bytes_mapping"] - before["peak_resident_bytes_mapping"]
    print(f"peak while mapping {after['peak_resident_bytes_mapping'] / 2**20:.0f} MiB (baseline "
          f"{before['peak_resident_bytes_mapping'] / 2**20:.0f} MiB), of the run {after['peak_resident_bytes'] / 2**20:.0f} "
          f"MiB; state {storage['state_bytes'] / 2**20:.0f} MiB, {touched / 2**20:.0f} MiB for the cells observed, "
          f"{observed_m2 / 1e6:.3f} km2")
    assert growth <= 1.5 * touched, (growth, touched)
