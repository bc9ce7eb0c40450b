"""The real Oxford Radar RobotCar scans in ../shared/data/real (skipped where absent)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

import radarmap
from radarmap.cli import main
from radarmap.formats import oxford
from radarmap.mapio import read_map_npz

REPO = Path(__file__).resolve().parents[1]


def test_the_eleven_scans_decode_with_poses(oxford_path):
    source = radarmap.create("source", {"type": "oxford", "path": str(oxford_path)})
    scans = list(source)
    assert len(scans) == 11 and source.n_scans_yielded == 11
    for scan in scans:
        assert scan.power.shape == (400, 3768) and scan.power.min() >= 1.0
        assert np.all(np.diff(scan.azimuth_timestamps_us) > 0)
        assert scan.ranges_m[-1] == pytest.approx(3767.5 * 0.0432)
    # 0.9 degree steps, turning clockwise seen from above (negative in radarmap's z-up frame)
    steps = np.diff(np.unwrap(scans[0].azimuths_rad))
    np.testing.assert_allclose(steps, -2 * math.pi * 14 / 5600)
    # the odometry chains to about 19.4 m of forward driving over the ten steps (datasets.md)
    first, last = scans[0].pose, scans[-1].pose
    odometry = oxford.read_odometry(oxford_path / "gt" / "radar_odometry.csv")
    stamps = [s.timestamp_us for s in scans]
    rows = np.isin(odometry.source_radar_us, stamps[1:])
    assert rows.sum() == 10 and odometry.xyyaw[rows, 0].sum() == pytest.approx(19.4, abs=0.1)
    assert last.x_m - first.x_m == pytest.approx(19.4, abs=0.5) and abs(last.y_m) < 1.0
    # within a revolution the car moves about 2 m: motion compensation matters
    spread = np.ptp(scans[5].poses_per_azimuth()[:, 0])
    assert 1.0 < spread < 3.0


@pytest.mark.slow
def test_the_conventions_align_scans_better_than_the_alternatives(oxford_path):
    spec = importlib.util.spec_from_file_location("oxford_conventions", REPO / "examples" / "oxford_conventions.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    distances = module.pair_distances(oxford_path)
    implemented, mirrored, rigid, _ = distances.values()
    # paired over the same scan pairs: the alternative must be worse by four standard errors
    for alternative in (mirrored, rigid):
        difference = alternative - implemented
        assert difference.mean() > 4 * difference.std(ddof=1) / math.sqrt(difference.size)


@pytest.mark.slow
def test_mapping_the_real_scans(oxford_path, tmp_path, capsys):
    code = main(["run", str(REPO / "configs" / "oxford.yaml"), "--set", f"source.path={oxford_path}",
                 "--out", str(tmp_path), "--quiet"])
    assert code == 0, capsys.readouterr().err
    record = json.loads((tmp_path / "run.json").read_text())
    assert record["scans"]["processed"] == 11 and record["metrics"] is None
    assert {p.name for p in tmp_path.iterdir()} >= {"map.npz", "map_mean.png", "map.pgm", "map.yaml"}
    occupancy = read_map_npz(tmp_path / "map.npz")
    # the radar reaches 163 m around a car that drove 20 m: most of the disc is observed
    observed_area = (occupancy.observations > 0).sum() * occupancy.spec.resolution_m ** 2
    assert observed_area == pytest.approx(math.pi * 162.8 ** 2 + 2 * 162.8 * 19.4, rel=0.05)
