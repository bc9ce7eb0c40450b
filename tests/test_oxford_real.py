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
from radarmap.pipeline import build_pipeline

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


@pytest.mark.parametrize("resolution_m", [0.5, 0.25])
def test_the_compiled_projection_equals_whole_array_numpy_on_a_real_scan(oxford_path, tmp_path, resolution_m):
    from reference.projection import cells_crossed_by_beams_reference, cells_of_bin_centres_reference

    from radarmap.grid import BlockStore
    from radarmap.projection import _BinValues, _cells_crossed_by_beams, _cells_of_bin_centres, _Window

    config = radarmap.read_config("oxford", [f"source.path={oxford_path}", "detector.type=os", "detector.rank=30",
                                             "likelihood.type=swerling1", "likelihood.non_detection=snr_prior"])
    pipeline = build_pipeline(config, output_dir=tmp_path).pipeline
    scan = next(iter(pipeline.source))
    power = pipeline.noise_model.whiten(scan.power, scan.ranges_m)
    detections = pipeline.detector.detect(power)
    bins = _BinValues(power.shape, detections, pipeline.likelihood.estimate(power, detections, pipeline.detector))
    poses = scan.poses_per_azimuth()
    window = _Window.of(scan, poses, BlockStore(radarmap.GridSpec(resolution_m=resolution_m)))
    centres = _cells_of_bin_centres(scan, poses, bins, window)
    expected = cells_of_bin_centres_reference(scan, poses, bins, window)
    np.testing.assert_array_equal(centres[1], expected[1])
    crossed = _cells_crossed_by_beams(scan, poses, centres[1], bins, window)
    expected_crossed = cells_crossed_by_beams_reference(scan, poses, centres[1], bins, window)
    assert crossed.cells.size > 100_000
    for got, want in ((centres[0], expected[0]), (crossed, expected_crossed)):
        for field in ("cells", "detected", "theta_d", "theta_d_std", "theta_fa", "theta_fa_std", "n_bins"):
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
