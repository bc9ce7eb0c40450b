"""The ``radiate`` source, on logs written by the tests and on the real sample (skipped where absent)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

import radarmap
from radarmap import ConfigError, DataError
from radarmap.cli import main

from conftest import REAL_DATA, REPO, require

RADIATE = REAL_DATA / "radiate-tiny-foggy"
# frame 3's fraction is 5000723 ns, which RADIATE prints unpadded as ".5000723"
TIMES_NS = [1574859771_505000723, 1574859771_755000723, 1574859772_005000723, 1574859772_245000723]
N_BINS = 50


def time_line(frame: int, time_ns: int) -> str:
    return f"Frame: {frame:06d} Time: {time_ns // 10**9}.{time_ns % 10**9}"


def write_log(folder, counts, times_ns=TIMES_NS):
    """Write ``Navtech_Polar/NNNNNN.png`` (counts shaped (n_bins, 400)) and ``Navtech_Polar.txt``."""
    (folder / "Navtech_Polar").mkdir(parents=True, exist_ok=True)
    for frame, image in enumerate(counts, start=1):
        Image.fromarray(image, mode="L").save(folder / "Navtech_Polar" / f"{frame:06d}.png")
    lines = [time_line(frame, t) for frame, t in enumerate(times_ns, start=1)]
    (folder / "Navtech_Polar.txt").write_text("\n".join(lines) + "\n")
    return folder


@pytest.fixture
def counts():
    rng = np.random.default_rng(3)
    images = rng.integers(0, 30, (len(TIMES_NS), N_BINS, 400), dtype=np.uint8)
    images[0, 7, 3] = 20        # bin 7 of azimuth 3: 10 dB
    images[0, 9, 3] = 40        # 20 dB
    images[0, 0, 0] = 0
    return images


@pytest.fixture
def log(tmp_path, counts):
    return write_log(tmp_path / "fog", counts)


def radiate(path, **params):
    return radarmap.create("source", {"type": "radiate", "path": str(path), **params})


def assert_second_scan_fails(make_source, second, cases):
    """For each case: damage the second scan's file, read one scan, then expect the DataError."""
    for name, (damage, message) in cases.items():
        damage()
        scans = iter(make_source())
        next(scans)
        with pytest.raises(DataError, match=message) as info:
            next(scans)
        assert str(info.value).startswith(str(second)), name


def map_one_return(tmp_path, source_type, range_m):
    """Map the synthetic log in ``tmp_path / "log"`` holding one strong return, and check that it
    lands at ``(0, -range_m)``, a quarter turn clockwise seen from above, and nowhere else."""
    (tmp_path / "log.yaml").write_text(
        f"source: {{type: {source_type}, path: log}}\n"
        "noise_model: {type: exponential}\n"
        "detector: {type: os, pfa: 1.0e-6, n_train: 10, n_guard: 2}\n"
        "likelihood: {type: fixed_pd, pd: 0.7}\n"
        "filter: {type: binary_bayes, clamp_min: null, clamp_max: null}\n"
        f"grid: {{resolution_m: 0.5, size_m: [{3 * range_m}, {3 * range_m}]}}\n"
        "output: {exporters: [npz]}\n")
    report = radarmap.run(tmp_path / "log.yaml", overrides=["source.resolution_m=0.5"], out=tmp_path / "out")
    assert report.record["config"]["source"]["path"] == str((tmp_path / "log").resolve())
    assert (tmp_path / "out" / "map.npz").is_file()
    occupancy = report.occupancy_map
    spec = occupancy.spec

    def mean_at(x_m, y_m):
        ix, iy = (int((v - o) // spec.resolution_m) for v, o in zip((x_m, y_m), spec.origin_m))
        return occupancy.mean[iy, ix]

    assert mean_at(0.0, -range_m) > 0.99
    assert mean_at(0.0, range_m) < 0.5 and mean_at(range_m, 0.0) < 0.5 and mean_at(-range_m, 0.0) < 0.5
    return report


def test_scans_decode_exactly(log, counts):
    source = radiate(log)
    scans = list(source)
    assert len(scans) == 4 and source.n_scans_yielded == 4
    for k, scan in enumerate(scans):
        assert scan.power.shape == (400, N_BINS) and scan.resolution_m == 0.173611
        np.testing.assert_array_equal(scan.power, 10.0 ** (counts[k].T.astype(float) * 0.5 / 10.0))
        assert scan.timestamp_us == TIMES_NS[k] // 1000
        # the median spacing of the frames is 250 ms: 625 µs per azimuth, from the frame time
        np.testing.assert_array_equal(scan.azimuth_timestamps_us, TIMES_NS[k] // 1000 + 625 * np.arange(400))
        assert scan.pose == radarmap.Pose2D() and scan.azimuth_poses is None
        assert scan.index == k and scan.label == str(log / "Navtech_Polar" / f"{k + 1:06d}.png")
    assert scans[2].timestamp_us == 1574859772_005000    # truncated µs; not .5000723 s read as a decimal
    assert scans[0].power[3, 7] == 10.0 and scans[0].power[3, 9] == 100.0 and scans[0].power[0, 0] == 1.0
    # column j is j/400 of a turn clockwise seen from above: negative in radarmap's z-up frame
    np.testing.assert_allclose(scans[0].azimuths_rad, -2 * math.pi * np.arange(400) / 400, atol=1e-15)
    assert scans[0].azimuths_rad[100] == pytest.approx(-math.pi / 2)


def test_parameters_scale_power_and_time(log, counts):
    scan = next(iter(radiate(log, db_per_count=1.0, scan_rate_hz=5.0, resolution_m=0.175)))
    assert scan.power[3, 7] == 100.0 and scan.resolution_m == 0.175
    np.testing.assert_array_equal(scan.azimuth_timestamps_us, TIMES_NS[0] // 1000 + 500 * np.arange(400))


def test_a_dropped_frame_does_not_stretch_the_scan_period(tmp_path, counts):
    log = write_log(tmp_path, counts[:3], TIMES_NS[:3])
    (log / "Navtech_Polar" / "000003.png").rename(log / "Navtech_Polar" / "000004.png")
    lines = (log / "Navtech_Polar.txt").read_text().splitlines()
    # frame 3 missing from the recording: 1 -> 2 is 250 ms, 2 -> 4 is 500 ms
    (log / "Navtech_Polar.txt").write_text("\n".join(lines[:2] + [time_line(4, TIMES_NS[1] + 500_000_000)]) + "\n")
    scans = list(radiate(log))
    assert [s.timestamp_us for s in scans] == [TIMES_NS[0] // 1000, TIMES_NS[1] // 1000,
                                               (TIMES_NS[1] + 500_000_000) // 1000]
    assert np.diff(scans[2].azimuth_timestamps_us).tolist() == [625] * 399


def test_max_scans(log):
    source = radiate(log, max_scans=2)
    scans = list(source)
    assert len(scans) == 2 and source.n_scans_yielded == 2 and source.expected_scans == 2
    assert "2 of 4 scans, 4.000 Hz" in source.describe()


def test_missing_folders_and_scans_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"source\.path: .*nowhere is not a folder; expected a RADIATE sequence"):
        radiate(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match=r"source\.path: .* has no Navtech_Polar/ folder of polar PNG scans"):
        radiate(tmp_path)
    (tmp_path / "Navtech_Polar").mkdir()
    with pytest.raises(ConfigError, match=r"source\.path: .*Navtech_Polar holds no \.png scans"):
        radiate(tmp_path)


def test_a_single_frame_needs_the_scan_rate(tmp_path, counts):
    log = write_log(tmp_path, counts[:1], TIMES_NS[:1])
    with pytest.raises(ConfigError, match=r"source\.scan_rate_hz: .*Navtech_Polar\.txt has no two consecutive "
                                          "frames to take the scan period from"):
        radiate(log)
    scan = next(iter(radiate(log, scan_rate_hz=4.0)))
    assert scan.azimuth_timestamps_us[1] - scan.azimuth_timestamps_us[0] == 625


@pytest.mark.parametrize(("lines", "message"), [
    ([], r"Navtech_Polar\.txt: is empty; expected one 'Frame: NNNNNN Time: <seconds>\.<nanoseconds>' line"),
    (["Frame: 000001 Time: 1574859771"],
     r"Navtech_Polar\.txt:1: expected 'Frame: NNNNNN Time: <seconds>\.<nanoseconds>', got 'Frame: 000001 Time: "
     r"1574859771'"),
    (["Frame: 000001 Time: 1574859771.7446602720"], r"Navtech_Polar\.txt:1: expected 'Frame: NNNNNN Time"),
    (["Frame: 000001 Time: 1.5e9"], r"Navtech_Polar\.txt:1: expected 'Frame: NNNNNN Time"),
    (["Frame: 000001 Time: 1574859771.5", "", "Frame: 000001 Time: 1574859771.7"],
     r"Navtech_Polar\.txt:3: frame 000001 is listed again \(first on line 1\)"),
    (["Frame: 000001 Time: 1574859771.500000000", "Frame: 000002 Time: 1574859771.250000000"],
     r"Navtech_Polar\.txt:2: Time of frame 000002 \(1574859771\.250000000 s\) is not after that of frame 000001 "
     r"\(1574859771\.500000000 s, line 1\); expected times rising with the frame number"),
    (["Frame: 000002 Time: 1574859771.5", "Frame: 000001 Time: 1574859771.5"],
     r"Navtech_Polar\.txt:1: Time of frame 000002 \(1574859771\.000000005 s\) is not after that of frame 000001 "
     r"\(1574859771\.000000005 s, line 2\)"),
])
def test_bad_timestamp_files(tmp_path, counts, lines, message):
    log = write_log(tmp_path, counts[:2])
    (log / "Navtech_Polar.txt").write_text("\n".join(lines))
    with pytest.raises(DataError, match=message) as info:
        radiate(log)
    assert str(info.value).startswith(str(log / "Navtech_Polar.txt"))


def test_missing_timestamps_and_misnamed_frames(log):
    (log / "Navtech_Polar.txt").rename(log / "times.txt")
    with pytest.raises(DataError, match=r"Navtech_Polar\.txt: no such file; expected one 'Frame: NNNNNN Time"):
        radiate(log)
    lines = (log / "times.txt").read_text().splitlines()
    (log / "Navtech_Polar.txt").write_text("\n".join(lines[:2] + lines[3:]) + "\n")
    with pytest.raises(DataError, match=r"000003\.png: frame 000003 has no line in .*Navtech_Polar\.txt; expected "
                                        r"'Frame: 000003 Time: <seconds>\.<nanoseconds>'"):
        radiate(log)
    (log / "Navtech_Polar.txt").write_text("\n".join(lines) + "\n")
    (log / "Navtech_Polar" / "3.png").write_bytes((log / "Navtech_Polar" / "000003.png").read_bytes())
    with pytest.raises(DataError, match=r"Navtech_Polar/3\.png: is frame 000003 like 000003\.png; expected one "
                                        "file per frame"):
        radiate(log)
    (log / "Navtech_Polar" / "3.png").rename(log / "Navtech_Polar" / "notes.png")
    with pytest.raises(DataError, match=r"notes\.png: file name is not a frame number \(expected "
                                        r"Navtech_Polar/NNNNNN\.png\)"):
        radiate(log)


def test_bad_images(log):
    second = log / "Navtech_Polar" / "000002.png"
    data = second.read_bytes()
    cases = {
        "truncated": (lambda: second.write_bytes(data[: len(data) // 2]), "cannot decode PNG .*corrupt or truncated"),
        "garbage": (lambda: second.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4), "cannot decode PNG"),
        "rgb": (lambda: Image.new("RGB", (400, N_BINS)).save(second),
                r"has image mode 'RGB', expected 8-bit grayscale \('L'\)"),
        "16-bit": (lambda: Image.fromarray(np.zeros((N_BINS, 400), np.uint16)).save(second),
                   r"has image mode 'I(;16)?', expected 8-bit grayscale"),
        "transposed": (lambda: Image.new("L", (N_BINS, 400)).save(second),
                       r"has shape \(400, 50\), expected 400 columns \(azimuths\) of range bins"),
        "shorter": (lambda: Image.new("L", (400, 40)).save(second),
                    r"has 40 range bins \(rows\), expected 50 like the scans before it"),
    }
    assert_second_scan_fails(lambda: radiate(log), second, cases)


def test_skipping_bad_scans(log, counts):
    second = log / "Navtech_Polar" / "000002.png"
    Image.new("RGB", (400, N_BINS)).save(second)
    with pytest.raises(DataError, match=r"000002\.png: has image mode 'RGB'"):
        list(radiate(log))
    source = radiate(log, on_bad_scan="skip", max_scans=3)
    assert [s.index for s in source] == [0, 2, 3] and source.n_scans_yielded == 3
    assert len(source.skipped_scans) == 1 and source.skipped_scans[0].startswith(f"{second}: has image mode 'RGB'")
    # a first scan that cannot be read fixes nothing for the others
    (log / "Navtech_Polar" / "000001.png").write_bytes(b"")
    Image.new("L", (400, 20)).save(second)
    source = radiate(log, on_bad_scan="skip")
    assert [(s.index, s.n_bins) for s in source] == [(1, 20)] and len(source.skipped_scans) == 3
    assert "has 50 range bins (rows), expected 20 like the scans before it" in source.skipped_scans[-1]


def test_a_bad_scan_is_one_line_from_the_command_line(log, capsys):
    (log / "Navtech_Polar" / "000003.png").write_bytes(b"not a png")
    code = main(["run", "--set", "source.type=radiate", "--set", f"source.path={log}", "--out", str(log / "out"),
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1
    assert err.startswith(f"radarmap: data error: {log / 'Navtech_Polar' / '000003.png'}: cannot decode PNG")
    assert not (log / "out").exists()


def test_a_pipeline_run_puts_a_return_where_the_convention_says(tmp_path):
    """A strong return in column 100 (a quarter turn clockwise: radarmap's -y) at bin 40."""
    rng = np.random.default_rng(0)
    images = rng.integers(0, 8, (4, N_BINS, 400), dtype=np.uint8)
    images[:, 40, 100] = 120
    write_log(tmp_path / "log", images)
    report = map_one_return(tmp_path, "radiate", 40.5 * 0.5)
    assert report.record["scans"]["processed"] == 4


def test_the_real_sample():
    path = require(RADIATE / "Navtech_Polar")
    source = radiate(path.parent)
    scans = list(source)
    assert len(scans) == 18 and source.n_scans_yielded == 18
    stamps = np.array([s.timestamp_us for s in scans])
    assert np.all(np.diff(stamps) > 0)
    assert stamps[0] == 1574859771_744660 and stamps[4] == 1574859772_696168
    with Image.open(path / "000001.png") as image:
        pixels = np.asarray(image)
    assert pixels.shape == (576, 400)
    np.testing.assert_array_equal(scans[0].power, 10.0 ** (pixels.T.astype(float) * 0.5 / 10.0))
    for scan in scans:
        assert scan.power.shape == (400, 576) and np.all(np.diff(scan.azimuth_timestamps_us) > 0)
        assert scan.ranges_m[-1] == pytest.approx(575.5 * 0.173611)
        # rows are ranges: the mean power falls from the near bins to the far ones (SOURCE.md)
        db = 10 * np.log10(scan.power)
        assert db[:, :50].mean() > db[:, -50:].mean() + 5
    # frames about 4 Hz apart: one revolution's azimuths span about 0.25 s
    span_us = scans[0].azimuth_timestamps_us[-1] - scans[0].azimuth_timestamps_us[0]
    assert span_us == pytest.approx(0.2475e6 * 399 / 400, rel=0.01)


@pytest.mark.slow
def test_the_real_sample_config_maps_it(tmp_path):
    require(RADIATE / "Navtech_Polar")
    report = radarmap.run(REPO / "configs" / "radiate.yaml", out=tmp_path)
    assert report.record["scans"]["processed"] == 18
    # the radar reaches 100 m around a sensor held at the origin: the disc is observed
    observed_area = (report.occupancy_map.observations > 0).sum() * report.occupancy_map.spec.resolution_m ** 2
    assert observed_area == pytest.approx(math.pi * 100.0 ** 2, rel=0.03)
