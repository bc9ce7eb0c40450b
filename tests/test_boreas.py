"""The ``boreas`` source, on logs written by the tests in the Oxford row layout."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

import radarmap
from radarmap import ConfigError, DataError
from radarmap.formats import oxford

from test_radiate import assert_second_scan_fails, map_one_return

# 2021-09-20 23:59:59.000000 UTC: the CIR204-H's last second
BEFORE_US = 1632182399_000000
ROWS = 6
BINS = 30
# uneven steps, as the CIR204-H's "wobble" gives; not i * 5600 / 6
ENCODER = np.array([0, 930, 1871, 2800, 3733, 4669])
STEP_US = 41_667


def write_scan(radar, stamp, counts=None, *, encoder=ENCODER, valid=None, times=None):
    if counts is None:
        counts = np.zeros((len(encoder), BINS), np.uint8)
    if times is None:
        times = stamp + STEP_US * np.arange(len(encoder))
    path = radar / f"{stamp}.png"
    oxford.encode_polar_png(path, times, encoder, counts, valid)
    return path


@pytest.fixture
def counts():
    images = np.random.default_rng(2).integers(0, 30, (3, ROWS, BINS), dtype=np.uint8)
    images[0, 4, 7] = 20        # azimuth 4, bin 7: 10 dB
    images[0, 4, 8] = 40
    return images


def write_log(folder, counts, first_us=BEFORE_US, period_us=250_000):
    radar = folder / "radar"
    radar.mkdir(parents=True, exist_ok=True)
    return [write_scan(radar, first_us + k * period_us, image) for k, image in enumerate(counts)]


@pytest.fixture
def log(tmp_path, counts):
    write_log(tmp_path, counts)
    return tmp_path


def boreas(path, **params):
    return radarmap.create("source", {"type": "boreas", "path": str(path), **params})


def test_scans_decode_exactly(log, counts):
    source = boreas(log)
    scans = list(source)
    assert len(scans) == 3 and source.n_scans_yielded == 3
    for k, scan in enumerate(scans):
        stamp = BEFORE_US + 250_000 * k
        assert scan.timestamp_us == stamp and scan.label == str(log / "radar" / f"{stamp}.png")
        np.testing.assert_array_equal(scan.azimuth_timestamps_us, stamp + STEP_US * np.arange(ROWS))
        np.testing.assert_array_equal(scan.power, 10.0 ** (counts[k].astype(float) * 0.5 / 10.0))
        # every row keeps its own encoder angle, clockwise seen from above (negative, z up)
        np.testing.assert_allclose(scan.azimuths_rad, -2 * math.pi * ENCODER / 5600, atol=1e-15)
        assert scan.pose == radarmap.Pose2D() and scan.azimuth_poses is None and scan.index == k
        assert scan.resolution_m == 0.0596
    assert scans[0].power[4, 7] == 10.0 and scans[0].power[4, 8] == 100.0
    assert scans[0].azimuths_rad[3] == pytest.approx(-2 * math.pi * 2800 / 5600)


@pytest.mark.parametrize(("first_us", "resolution_m"), [
    (BEFORE_US + 999_999, 0.0596),          # 1632182399.999999 s
    (BEFORE_US + 1_000_000, 0.04381),       # 1632182400 s: the CIR304-H
    (1700000000_000000, 0.04381),
    (1606417230_000000, 0.0596),
])
def test_the_resolution_follows_the_sensor_of_the_day(tmp_path, counts, first_us, resolution_m):
    write_log(tmp_path, counts[:1], first_us=first_us)
    assert next(iter(boreas(tmp_path))).resolution_m == resolution_m
    assert next(iter(boreas(tmp_path, resolution_m=0.05))).resolution_m == 0.05


def test_a_log_across_the_change_takes_each_scans_own(tmp_path, counts):
    write_log(tmp_path, counts[:2], first_us=BEFORE_US + 999_999 - 250_000 + 1)
    assert [s.resolution_m for s in boreas(tmp_path)] == [0.0596, 0.04381]


def test_parameters_and_invalid_rows(tmp_path, counts):
    radar = tmp_path / "radar"
    radar.mkdir()
    write_scan(radar, BEFORE_US, counts[0], valid=np.array([True, False, True, True, True, False]))
    scan = next(iter(boreas(tmp_path, db_per_count=1.0, encoder_size=7000)))
    assert scan.n_azimuths == 4 and scan.power[3, 7] == 100.0      # row 4 of the file
    np.testing.assert_allclose(scan.azimuths_rad, -2 * math.pi * ENCODER[[0, 2, 3, 4]] / 7000, atol=1e-15)
    np.testing.assert_array_equal(scan.azimuth_timestamps_us, BEFORE_US + STEP_US * np.array([0, 2, 3, 4]))


def test_max_scans(log):
    source = boreas(log, max_scans=2)
    assert len(list(source)) == 2 and source.n_scans_yielded == 2 and source.expected_scans == 2
    assert source.describe() == f"boreas: {log} (2 of 3 scans)"


def test_missing_folders_and_scans_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"source\.path: .*nowhere is not a folder; expected a Boreas sequence"):
        boreas(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match=r"source\.path: .* has no radar/ folder of polar PNG scans"):
        boreas(tmp_path)
    (tmp_path / "radar").mkdir()
    with pytest.raises(ConfigError, match=r"source\.path: .*radar holds no \.png scans"):
        boreas(tmp_path)
    (tmp_path / "radar" / "scan-1.png").write_bytes(b"")
    with pytest.raises(DataError, match=r"scan-1\.png: file name is not a UNIX timestamp in microseconds "
                                        r"\(expected radar/<timestamp>\.png\)"):
        boreas(tmp_path)


def test_bad_scans(log):
    second = sorted((log / "radar").glob("*.png"))[1]
    stamp = int(second.stem)
    data = second.read_bytes()
    cases = {
        "truncated": (lambda: second.write_bytes(data[: len(data) // 2]), "cannot decode PNG .*corrupt or truncated"),
        "rgb": (lambda: Image.new("RGB", (BINS + 11, ROWS)).save(second),
                r"has image mode 'RGB', expected 8-bit grayscale \('L'\)"),
        "16-bit": (lambda: Image.fromarray(np.zeros((ROWS, BINS + 11), np.uint16)).save(second),
                   r"has image mode 'I(;16)?', expected 8-bit grayscale"),
        "narrow": (lambda: Image.new("L", (11, ROWS)).save(second),
                   r"has shape \(6, 11\), expected rows of 11 metadata bytes followed by range bins"),
        "bins": (lambda: write_scan(log / "radar", stamp, np.zeros((ROWS, 20), np.uint8)),
                 "has 20 range bins, expected 30 like the scans before it"),
        "invalid": (lambda: write_scan(log / "radar", stamp, valid=np.zeros(ROWS, bool)),
                    r"no azimuth has the valid flag \(byte 10 = 255\)"),
        "backwards": (lambda: write_scan(log / "radar", stamp, times=stamp + np.array([0, 5, 4, 6, 7, 8])),
                      "azimuth timestamps decrease at row 2"),
        "far from the name": (lambda: write_scan(log / "radar", stamp, times=stamp + 2_000_000 + np.arange(ROWS)),
                              r"its first azimuth is stamped \d+, \+2\.000 s from the file name"),
        "overlapping": (lambda: write_scan(log / "radar", stamp, times=stamp - 100_000 + np.arange(ROWS)),
                        rf"its first azimuth is stamped {stamp - 100_000}, before the last azimuth of the scan before "
                        rf"it \({BEFORE_US + 5 * STEP_US}\); expected scans in time order"),
        "encoder": (lambda: write_scan(log / "radar", stamp, encoder=np.array([0, 1, 2, 5600, 4, 5])),
                    "encoder count 5600 at row 3 is not below the encoder size 5600"),
    }
    assert_second_scan_fails(lambda: boreas(log), second, cases)


def test_skipping_bad_scans(log):
    second = sorted((log / "radar").glob("*.png"))[1]
    stamp = int(second.stem)
    # starts before the first scan ends, and ends after the third starts
    write_scan(log / "radar", stamp, times=stamp - 100_000 + 80_000 * np.arange(ROWS))
    with pytest.raises(DataError, match=r"its first azimuth is stamped \d+, before the last azimuth"):
        list(boreas(log))
    source = boreas(log, on_bad_scan="skip", max_scans=2)
    scans = list(source)
    assert [s.index for s in scans] == [0, 2] and source.n_scans_yielded == 2
    assert [s.resolution_m for s in scans] == [0.0596, 0.0596]
    assert len(source.skipped_scans) == 1 and source.skipped_scans[0].startswith(f"{second}: its first azimuth")


def test_a_late_last_azimuth_is_its_own_scans_fault_not_the_next_ones(log):
    """One scan's last row stamped an hour late: that scan is the bad one (the scans after it
    were refused instead, each as beginning before it ended)."""
    first, second, third = sorted((log / "radar").glob("*.png"))
    stamp = int(second.stem)
    times = stamp + STEP_US * np.arange(ROWS)
    times[-1] += 3_600_000_000
    write_scan(log / "radar", stamp, times=times)
    with pytest.raises(DataError, match=rf"{second.name}: its azimuths span 3600\.\d+ s \(row {ROWS - 1} is stamped"):
        list(boreas(log))
    source = boreas(log, on_bad_scan="skip")
    assert [s.index for s in source] == [0, 2] and len(source.skipped_scans) == 1


def test_a_pipeline_run_puts_a_return_where_the_convention_says(tmp_path):
    """A strong return at encoder 1400 (a quarter turn clockwise: radarmap's -y) at bin 40."""
    rng = np.random.default_rng(0)
    radar = tmp_path / "log" / "radar"
    radar.mkdir(parents=True)
    encoder = 14 * np.arange(400)
    for k in range(3):
        image = rng.integers(0, 8, (400, 60), dtype=np.uint8)
        image[100, 40] = 120
        stamp = BEFORE_US + 250_000 * k
        write_scan(radar, stamp, image, encoder=encoder, times=stamp + 625 * np.arange(400))
    report = map_one_return(tmp_path, "boreas", 40.5 * 0.5)
    assert report.record["scans"]["processed"] == 3


def test_the_automatic_resolution_is_recorded_as_null(tmp_path, log):
    (tmp_path / "log.yaml").write_text(
        "source: {type: boreas, path: .}\nnoise_model: exponential\ndetector: {type: fixed, pfa: 1.0e-3}\n"
        "likelihood: fixed_pd\nfilter: binary_bayes\ngrid: {resolution_m: 0.5, size_m: [10.0, 10.0]}\n"
        "output: {exporters: [npz]}\n")
    report = radarmap.run(tmp_path / "log.yaml", out=tmp_path / "out")
    assert report.record["config"]["source"]["resolution_m"] is None
    assert report.record["scans"]["processed"] == 3
