"""The Oxford log format and the ``oxford`` source, on logs written by the tests."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

import radarmap
from radarmap import BuildContext, ConfigError, DataError, GridSpec
from radarmap.formats import oxford
from radarmap.geometry import compose, inverse


def test_polar_png_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    stamps = 1547131046353776 + np.arange(5) * 625
    encoder = np.array([13, 27, 41, 55, 5599])
    counts = rng.integers(0, 256, (5, 40), dtype=np.uint8)
    oxford.encode_polar_png(tmp_path / "s.png", stamps, encoder, counts)
    with Image.open(tmp_path / "s.png") as image:
        assert image.mode == "L" and image.size == (51, 5)
    decoded = oxford.decode_polar_png(tmp_path / "s.png")
    np.testing.assert_array_equal(decoded.timestamps_us, stamps)
    np.testing.assert_array_equal(decoded.encoder, encoder)
    np.testing.assert_array_equal(decoded.counts, counts)
    assert decoded.valid.all()


def test_bad_pngs_are_clear_errors(tmp_path):
    good = tmp_path / "good.png"
    oxford.encode_polar_png(good, np.arange(4), np.arange(4), np.zeros((4, 30), np.uint8))
    data = good.read_bytes()
    (tmp_path / "truncated.png").write_bytes(data[: len(data) // 2])
    (tmp_path / "garbage.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4)
    Image.new("RGB", (20, 4)).save(tmp_path / "rgb.png")
    Image.new("L", (8, 4)).save(tmp_path / "narrow.png")
    oxford.encode_polar_png(tmp_path / "backwards.png", np.array([5, 4, 3, 2]), np.arange(4), np.zeros((4, 30), np.uint8))
    oxford.encode_polar_png(tmp_path / "encoder.png", np.arange(4), np.array([0, 1, 6000, 3]), np.zeros((4, 30), np.uint8))
    oxford.encode_polar_png(tmp_path / "repeat.png", np.arange(4), np.array([7, 21, 21, 35]), np.zeros((4, 30), np.uint8))
    cases = {
        "truncated.png": "cannot decode PNG .*corrupt or truncated",
        "garbage.png": "cannot decode PNG",
        "rgb.png": "has image mode 'RGB', expected 8-bit grayscale",
        "narrow.png": r"has shape \(4, 8\), expected rows of 11 metadata bytes",
        "backwards.png": "azimuth timestamps decrease at row 1",
        "encoder.png": "encoder count 6000 at row 2 is not below the encoder size 5600",
        "repeat.png": "encoder count 21 appears at rows 1 and 2",
        "missing.png": "no such file",
    }
    for name, pattern in cases.items():
        with pytest.raises(DataError, match=pattern) as info:
            oxford.decode_polar_png(tmp_path / name)
        assert str(info.value).startswith(str(tmp_path / name))


def test_power_and_angle_conversions():
    counts = np.arange(256, dtype=np.uint8)
    power = oxford.counts_to_power(counts, 0.5)
    assert power[0] == 1.0 and power[20] == pytest.approx(10.0)      # 20 counts of 0.5 dB = 10 dB
    np.testing.assert_array_equal(oxford.power_to_counts(power, 0.5), counts)
    assert oxford.power_to_counts(np.array([0.0, 1e-9, 1e40]), 0.5).tolist() == [0, 0, 255]
    encoder = np.array([0, 13, 1400, 2800, 5599])
    azimuth = oxford.encoder_to_azimuth(encoder)
    assert azimuth[2] == pytest.approx(-math.pi / 2)   # a quarter turn clockwise seen from above
    np.testing.assert_array_equal(oxford.azimuth_to_encoder(azimuth), encoder)


def test_pose_reflection_preserves_composition():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=3), rng.normal(size=3)
    flip = oxford.oxford_to_radarmap
    np.testing.assert_allclose(flip(compose(a, b)), compose(flip(a), flip(b)), atol=1e-12)
    np.testing.assert_allclose(flip(flip(a)), a)


def write_odometry(path, rows):
    header = ",".join(oxford.ODOMETRY_COLUMNS)
    lines = [header] + [f"{s},{d},{x},{y},0,0,0,{yaw},{sr},{dr}" for s, d, x, y, yaw, sr, dr in rows]
    path.write_text("\n".join(lines) + "\n")


def test_odometry_errors_name_file_line_and_column(tmp_path):
    path = tmp_path / "odo.csv"
    path.write_text("source_timestamp,x\n1,2\n")
    with pytest.raises(DataError, match=r"odo\.csv: header lacks column\(s\) destination_timestamp, y, z"):
        oxford.read_odometry(path)
    write_odometry(path, [(10, 5, "1.0", "abc", "0", 3, 1)])
    with pytest.raises(DataError, match=r"odo\.csv:2: column 'y' is 'abc', expected a number"):
        oxford.read_odometry(path)
    with pytest.raises(DataError, match="no such odometry file"):
        oxford.read_odometry(tmp_path / "none.csv")


def test_keyframes_chain_rows_in_radarmaps_axes_and_report_gaps(tmp_path):
    path = tmp_path / "odo.csv"
    # scans 100, 200, 300 (file stamps); poses at mid-scan 150, 250, 350; one row before and after
    write_odometry(path, [(150, 50, 1.0, 0.0, 0.0, 100, 0), (250, 150, 2.0, -0.5, -0.1, 200, 100),
                          (350, 250, 2.0, 0.0, 0.2, 300, 200), (450, 350, 1.0, 0.0, 0.0, 400, 300)])
    times, poses, first = oxford.scan_keyframes(oxford.read_odometry(path), [100, 200, 300], "odo.csv")
    assert times.tolist() == [50, 150, 250, 350, 450] and first == 1
    step1 = oxford.oxford_to_radarmap([2.0, -0.5, -0.1])
    step2 = oxford.oxford_to_radarmap([2.0, 0.0, 0.2])
    np.testing.assert_allclose(poses[1], [0, 0, 0])
    np.testing.assert_allclose(poses[2], step1)
    np.testing.assert_allclose(poses[3], compose(step1, step2))
    np.testing.assert_allclose(poses[0], inverse([1.0, 0.0, 0.0]))
    assert poses[2][1] == pytest.approx(0.5)      # Oxford's y right becomes y left
    with pytest.raises(DataError, match=r"odo\.csv: no row links scan 300 to scan 333"):
        oxford.scan_keyframes(oxford.read_odometry(path), [200, 300, 333], "odo.csv")


@pytest.fixture
def simulated_log(tmp_path):
    """Eight scans of the simulated car park, written in the Oxford format."""
    context = BuildContext(grid=GridSpec(), rng=np.random.default_rng(5))
    source = radarmap.create("source", {"type": "simulator", "scene": "carpark", "n_scans": 8, "n_azimuths": 80,
                                        "n_bins": 200, "resolution_m": 0.4}, context=context)
    assert oxford.write_log(source, tmp_path, db_per_count=0.5) == 8
    return source, tmp_path


def test_simulated_log_reads_back_as_the_simulated_scans(simulated_log):
    source, path = simulated_log
    reader = radarmap.create("source", {"type": "oxford", "path": str(path), "resolution_m": 0.4})
    written, read = list(source), list(reader)
    assert reader.n_scans_yielded == 8 and len(read) == 8
    for a, b in zip(written, read):
        assert b.timestamp_us == a.timestamp_us and b.power.shape == a.power.shape
        np.testing.assert_array_equal(b.azimuth_timestamps_us, a.azimuth_timestamps_us)
        np.testing.assert_array_equal(b.power, oxford.counts_to_power(oxford.power_to_counts(a.power, 0.5), 0.5))
        np.testing.assert_allclose(np.cos(b.azimuths_rad - a.azimuths_rad), 1.0, atol=1e-12)
        # the path is straight here (x from 5 to 15 m): interpolated poses are exact to the µs stamps
        np.testing.assert_allclose(b.poses_per_azimuth(), a.poses_per_azimuth(), atol=1e-4)
    assert (path / "radar.timestamps").read_text().splitlines()[0] == f"{written[0].timestamp_us} 1"


def test_max_scans_and_identity_poses(simulated_log):
    _, path = simulated_log
    reader = radarmap.create("source", {"type": "oxford", "path": str(path), "max_scans": 3, "poses": "identity"})
    scans = list(reader)
    assert len(scans) == 3 and reader.n_scans_yielded == 3 and reader.expected_scans == 3
    assert all(np.all(s.poses_per_azimuth() == 0) for s in scans)


def test_bad_logs(simulated_log):
    _, path = simulated_log
    pngs = sorted((path / "radar").glob("*.png"))
    # a scan of another width
    stamps = np.arange(80) + int(pngs[3].stem)
    oxford.encode_polar_png(pngs[3], stamps, np.arange(80), np.zeros((80, 150), np.uint8))
    with pytest.raises(DataError, match=rf"{pngs[3].name}: has 150 range bins, expected 200"):
        list(radarmap.create("source", {"type": "oxford", "path": str(path)}))
    # odometry that stops short of the log
    rows = (path / "gt" / "radar_odometry.csv").read_text().splitlines()
    (path / "gt" / "radar_odometry.csv").write_text("\n".join(rows[:4]) + "\n")
    with pytest.raises(DataError, match=r"radar_odometry\.csv: no row links scan \d+ to scan \d+"):
        list(radarmap.create("source", {"type": "oxford", "path": str(path)}))
    (path / "radar" / "notes.png").write_bytes(b"")
    with pytest.raises(DataError, match=r"notes\.png: file name is not a UNIX timestamp"):
        radarmap.create("source", {"type": "oxford", "path": str(path)})


def test_missing_odometry_is_a_config_error(simulated_log):
    _, path = simulated_log
    (path / "gt" / "radar_odometry.csv").unlink()
    with pytest.raises(ConfigError, match=r"source.poses: odometry, but .*radar_odometry\.csv does not exist"):
        radarmap.create("source", {"type": "oxford", "path": str(path)})


def test_conflicting_odometry_rows_and_uncovered_or_misnamed_scans(simulated_log):
    _, path = simulated_log
    odometry = path / "gt" / "radar_odometry.csv"
    rows = odometry.read_text().splitlines()
    fields = rows[3].split(",")
    fields[2] = str(float(fields[2]) + 1.0)
    odometry.write_text("\n".join(rows + [",".join(fields)]) + "\n")
    with pytest.raises(DataError, match=r"radar_odometry\.csv: rows 4 and 9 both give the pose of scan \d+, with "
                                        "different values"):
        list(radarmap.create("source", {"type": "oxford", "path": str(path)}))
    odometry.write_text("\n".join(rows + [rows[3]]) + "\n")     # an identical repeat is harmless
    assert len(list(radarmap.create("source", {"type": "oxford", "path": str(path)}))) == 8

    pngs = sorted((path / "radar").glob("*.png"))
    image = oxford.decode_polar_png(pngs[5])
    oxford.encode_polar_png(pngs[5], image.timestamps_us + 3_600_000_000, image.encoder, image.counts)
    with pytest.raises(DataError, match=rf"{pngs[5].name}: its first azimuth is stamped \d+, \+3600\.000 s from the "
                                        "file name"):
        list(radarmap.create("source", {"type": "oxford", "path": str(path)}))
    oxford.encode_polar_png(pngs[5], image.timestamps_us, image.encoder, image.counts)
    # pose times an hour off the scans' own: poses would be extrapolated far away; refuse
    table = oxford.read_odometry(odometry)
    shifted = oxford.Odometry(table.source_us + 3_600_000_000, table.destination_us + 3_600_000_000,
                              table.source_radar_us, table.destination_radar_us, table.xyyaw)
    oxford.write_odometry(odometry, shifted)
    with pytest.raises(DataError, match=rf"{pngs[0].name}: its azimuths \(\d+ to \d+ µs\) lie outside the odometry's "
                                        r"poses \(\d+ to \d+ µs\) by more than one scan"):
        list(radarmap.create("source", {"type": "oxford", "path": str(path)}))


def test_poses_round_trip_on_a_turn(tmp_path):
    """Scans 69 to 72 lie on the first corner's arc (85 m to 92.9 m of the loop, 1 rad/s): the
    mid-scan keys and constant-velocity interpolation reproduce the arc. Where the simulated
    path's curvature jumps (entering and leaving the arc) the interpolation cannot follow
    within a scan; those scans are not compared."""
    context = BuildContext(grid=GridSpec(), rng=np.random.default_rng(5))
    source = radarmap.create("source", {"type": "simulator", "n_scans": 74, "n_azimuths": 60, "n_bins": 50,
                                        "resolution_m": 0.4}, context=context)
    oxford.write_log(source, tmp_path)
    reader = radarmap.create("source", {"type": "oxford", "path": str(tmp_path), "resolution_m": 0.4})
    for a, b in zip(source, reader):
        if 69 <= a.index <= 72:
            error = a.poses_per_azimuth() - b.poses_per_azimuth()
            assert np.abs(error[:, :2]).max() < 1e-4 and np.abs(error[:, 2]).max() < 1e-5


def test_simulate_refuses_more_azimuths_than_encoder_counts(tmp_path, capsys):
    """5600 azimuths on Oxford's 5600 counts a turn round onto shared counts: the log could not
    be read back, so none is written."""
    from radarmap.cli import main

    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--set", "n_azimuths=5600", "--set", "n_bins=10",
                 "--set", "n_scans=1"]) == 1
    assert "its 5600 azimuths fall on 3533 distinct encoder counts of 5600" in capsys.readouterr().err
    assert not out.exists()


def _poses(path, **params):
    source = radarmap.create("source", {"type": "oxford", "path": str(path), "resolution_m": 0.4, **params})
    return {scan.timestamp_us: scan.pose.as_array() for scan in source}, source


def test_a_bad_first_scan_skipped_leaves_the_map_frame_scan_zeros(simulated_log):
    _, path = simulated_log
    intact, _ = _poses(path)
    first = sorted((path / "radar").glob("*.png"))[0]
    first.write_bytes(first.read_bytes()[:100])
    skipped, source = _poses(path, on_bad_scan="skip")
    assert len(source.skipped_scans) == 1 and len(skipped) == 7
    for stamp, pose in skipped.items():
        np.testing.assert_array_equal(pose, intact[stamp])


def test_a_missing_scan_file_is_bridged_by_the_odometry_through_it(simulated_log):
    _, path = simulated_log
    intact, _ = _poses(path)
    missing = sorted((path / "radar").glob("*.png"))[3]
    missing.unlink()
    read, _ = _poses(path)
    assert len(read) == 7 and int(missing.stem) not in read
    for stamp, pose in read.items():
        np.testing.assert_allclose(pose, intact[stamp], atol=1e-9)


def test_scans_the_odometry_does_not_reach_are_bad_scans_when_skipping(simulated_log):
    _, path = simulated_log
    odometry = path / "gt" / "radar_odometry.csv"
    rows = odometry.read_text().splitlines()
    last = sorted((path / "radar").glob("*.png"))[-1]
    # without the row that takes the second last scan to the last (source_radar_timestamp, column 9)
    odometry.write_text("\n".join(r for r in rows if r.split(",")[8:9] != [last.stem]) + "\n")
    with pytest.raises(DataError, match=rf"no row links scan \d+ to scan {last.stem}"):
        _poses(path)
    read, source = _poses(path, on_bad_scan="skip")
    assert len(read) == 7 and len(source.skipped_scans) == 1
    assert "the odometry does not cover this scan" in source.skipped_scans[0]


def test_a_first_scan_the_odometry_does_not_hold_is_an_error_even_when_skipping(simulated_log):
    """The row from scan 0 to scan 1 missing (scan 0 then in no row), or a stray file before the
    first scan: the map frame is the first scan's pose, which the odometry does not reach, so no
    scan can be placed; skipping cannot mend it. Before, with one key left and a margin of a
    second around it, four scans were mapped at scan 0's pose (the car had moved 3.75 m); with a
    stray first, only the stray was mapped, at the identity, and every real scan skipped."""
    _, path = simulated_log
    odometry = path / "gt" / "radar_odometry.csv"
    rows = odometry.read_text().splitlines()
    files = sorted((path / "radar").glob("*.png"))
    odometry.write_text("\n".join(r for r in rows if r.split(",")[8:9] != [files[1].stem]) + "\n")
    with pytest.raises(DataError, match=rf"no row holds the first scan, {files[0].stem}"):
        _poses(path, on_bad_scan="skip")
    odometry.write_text("\n".join(rows) + "\n")
    image = oxford.decode_polar_png(files[0])
    stray = path / "radar" / f"{int(files[0].stem) - 300_000}.png"
    oxford.encode_polar_png(stray, image.timestamps_us - 300_000, image.encoder, image.counts, image.valid)
    with pytest.raises(DataError, match=rf"no row holds the first scan, {stray.stem}"):
        _poses(path, on_bad_scan="skip")


def test_a_stray_scan_the_odometry_does_not_know_is_skipped_and_the_scans_after_it_kept(simulated_log):
    """A PNG between two scans that the odometry links directly: skipping, the stray is the bad
    scan and every other scan keeps its pose. Before, chaining stopped at the stray: the stray
    was mapped at the next scan's key, and the six scans after it were skipped."""
    _, path = simulated_log
    intact, _ = _poses(path)
    files = sorted((path / "radar").glob("*.png"))
    stray = path / "radar" / f"{int(files[2].stem) + 100_000}.png"
    image = oxford.decode_polar_png(files[2])
    oxford.encode_polar_png(stray, image.timestamps_us + 100_000, image.encoder, image.counts, image.valid)
    read, source = _poses(path, on_bad_scan="skip")
    assert sorted(read) == sorted(intact) and len(source.skipped_scans) == 1
    assert str(stray) in source.skipped_scans[0]
    for stamp, pose in read.items():
        np.testing.assert_allclose(pose, intact[stamp], atol=1e-9)
    with pytest.raises(DataError, match="no row links scan"):
        _poses(path)


def test_without_motion_compensation_the_map_frame_is_still_the_first_azimuths(simulated_log):
    """Each scan at its own (mid-scan) key, in the frame of scan 0's first azimuth, as the
    docstring says and as the simulator's truth is written; before, the frame was scan 0's
    mid-scan pose, half a revolution of travel (0.62 m at 5 m/s) from the truth's."""
    source, path = simulated_log
    uncompensated, _ = _poses(path, motion_compensation=False)
    compensated = radarmap.create("source", {"type": "oxford", "path": str(path), "resolution_m": 0.4})
    for scan in compensated:
        middle = scan.poses_per_azimuth()[len(scan.azimuths_rad) // 2]
        np.testing.assert_allclose(uncompensated[scan.timestamp_us][:2], middle[:2], atol=0.02)


def test_a_single_scan_log_is_compensated_at_its_own_speed(simulated_log):
    """One scan, the odometry's row from it to the next: its key at its own mid-scan time. Before,
    the key sat at its first azimuth and the motion was spread over 1.5 revolutions (2/3 of the
    speed)."""
    _, path = simulated_log
    one = next(iter(radarmap.create("source", {"type": "oxford", "path": str(path), "resolution_m": 0.4,
                                               "max_scans": 1})))
    two = next(iter(radarmap.create("source", {"type": "oxford", "path": str(path), "resolution_m": 0.4,
                                               "max_scans": 2})))
    np.testing.assert_allclose(one.poses_per_azimuth(), two.poses_per_azimuth(), atol=1e-9)


def test_an_odometry_file_with_a_byte_order_mark_reads(simulated_log):
    _, path = simulated_log
    intact, _ = _poses(path)
    odometry = path / "gt" / "radar_odometry.csv"
    odometry.write_bytes(b"\xef\xbb\xbf" + odometry.read_bytes())        # as a spreadsheet saves it
    read, _ = _poses(path)
    assert read.keys() == intact.keys()


@pytest.mark.parametrize("setting, message", [
    ("scan_rate_hz=0.5", "--set scan_rate_hz: the oxford source reads revolutions of at most 1 s"),
    ("start_time_us=-1000000", "--set start_time_us: the log's files are named by UNIX time in microseconds"),
])
def test_simulate_refuses_a_log_the_oxford_source_would_refuse(tmp_path, capsys, setting, message):
    from radarmap.cli import main

    assert main(["simulate", "--out", str(tmp_path / "log"), "--set", "n_scans=2", "--set", setting]) == 1
    assert message in capsys.readouterr().err and not (tmp_path / "log").exists()


def test_rows_flagged_invalid_are_not_checked_whatever_their_metadata(simulated_log):
    """A dropped azimuth flagged invalid (byte 10 not 255) with its metadata zeroed, the first row
    and one in the middle: the scan reads without them. Before, their zero timestamps and encoder
    counts failed the scan ("azimuth timestamps decrease"), where the rosbag reader ignored them."""
    _, path = simulated_log
    first = sorted((path / "radar").glob("*.png"))[0]
    image = oxford.decode_polar_png(first)
    times, encoder, valid = image.timestamps_us.copy(), image.encoder.copy(), image.valid.copy()
    for row in (0, 10):
        times[row], encoder[row], valid[row] = 0, 0, False
    oxford.encode_polar_png(first, times, encoder, image.counts, valid)
    scan = next(iter(radarmap.create("source", {"type": "oxford", "path": str(path), "resolution_m": 0.4})))
    assert scan.n_azimuths == len(valid) - 2
    np.testing.assert_array_equal(scan.azimuth_timestamps_us, image.timestamps_us[valid])


def test_simulate_writes_the_log_config_of_the_scene_it_ran(tmp_path):
    """--set scene=... (after the default --scene carpark) simulated that scene, but log.yaml
    named the car park and mapped the log on its grid and pipeline."""
    from radarmap.cli import main

    assert main(["simulate", "--out", str(tmp_path / "log"), "--set", "n_scans=2", "--set", "scene=single_bearing"]) == 0
    text = (tmp_path / "log" / "log.yaml").read_text()
    assert "--scene single_bearing" in text
    assert radarmap.read_config(tmp_path / "log" / "log.yaml").data["grid"] == \
        radarmap.read_config("single_bearing").data["grid"]


def test_the_log_config_of_an_envelope_simulation_whitens_a_rayleigh_envelope(tmp_path):
    """A log of the envelope (output: envelope) was mapped with the exponential noise model of
    power, whose whitening of an envelope is wrong: its false-alarm rate is not the design's."""
    from radarmap.cli import main

    for output, noise_model in (("envelope", "rayleigh"), ("power", "exponential")):
        folder = tmp_path / output
        assert main(["simulate", "--out", str(folder), "--set", "n_scans=2", "--set", "n_azimuths=40",
                     "--set", f"output={output}"]) == 0
        config = radarmap.read_config(folder / "log.yaml")
        assert config.data["noise_model"]["type"] == noise_model
    # each log whitened by its config: the same power (the same draws; an envelope's count is half
    # the power's dB, so the two logs round differently), where the exponential model on the
    # envelope gives about its square root
    from radarmap.pipeline import build_pipeline

    def median_whitened(folder, *overrides):
        pipeline = build_pipeline(radarmap.read_config(folder / "log.yaml", list(overrides))).pipeline
        scan = next(iter(pipeline.source))
        return float(np.median(pipeline.noise_model.whiten(scan.power, scan.ranges_m)))

    power = median_whitened(tmp_path / "power")
    assert 0.85 < median_whitened(tmp_path / "envelope") / power < 1.15
    assert median_whitened(tmp_path / "envelope", "noise_model.type=exponential") / power < 0.5
