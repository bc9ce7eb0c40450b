"""The navtech source against the loopback emulator: round trips, every injected fault, the CLI."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml

from radarmap import BuildContext, DataError, GridSpec, create
from radarmap.cli import main
from radarmap_plugins.navtech.counts import counts_to_power
from radarmap_plugins.navtech.emulator import Emulator, Fault, OxfordLog
from radarmap.mapio import read_map_npz

N_SCANS, N_AZIMUTHS = 4, 100


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    folder = tmp_path_factory.mktemp("log") / "carpark"
    assert main(["simulate", "--out", str(folder), "--set", f"n_scans={N_SCANS}",
                 "--set", f"n_azimuths={N_AZIMUTHS}"]) == 0
    return folder


def build(section: dict):
    return create("source", section, context=BuildContext(GridSpec(), np.random.default_rng(0)))


def from_file(path, **extra):
    resolution = yaml.safe_load((path / "log.yaml").read_text())["source"]["resolution_m"]
    return list(build({"type": "oxford", "path": str(path), "poses": "identity", "resolution_m": resolution,
                       **extra}))


def navtech(port: int, **extra):
    """The source, with ``when_behind: block``: the emulator at rate 0 sends as fast as it is
    read, and these tests expect every revolution (tests/test_live_source.py drops them)."""
    return build({"type": "navtech", "port": port, "read_timeout_s": 1.0, "backoff_s": 0.05,
                  "start_fallback_s": 0.3, "when_behind": "block", **extra})


def emulator(path, *, repeat=1, **options) -> Emulator:
    replay = OxfordLog(path, yaml.safe_load((path / "log.yaml").read_text())["source"]["resolution_m"])
    return Emulator(replay.rows(repeat), replay.configuration(), rate=0, keepalive_s=0.05, **options)


def assert_same_scan(received, expected):
    np.testing.assert_array_equal(received.power, expected.power)
    np.testing.assert_array_equal(received.azimuths_rad, expected.azimuths_rad)
    np.testing.assert_array_equal(received.azimuth_timestamps_us, expected.azimuth_timestamps_us)
    assert received.resolution_m == pytest.approx(expected.resolution_m, rel=1e-7)


def test_scans_from_the_emulator_equal_the_logs(log):
    expected = from_file(log)
    with emulator(log, repeat=0) as emu:                      # a radar that goes on turning
        source = navtech(emu.port, max_scans=N_SCANS)
        assert source.describe().startswith(f"navtech radar at 127.0.0.1:{emu.port}: {N_AZIMUTHS} azimuths x")
        received = list(source)
        time.sleep(0.2)
        assert emu.stops_received == 1                     # a clean stop: message 22, then close
    assert len(received) == N_SCANS
    for got, want in zip(received, expected):
        assert_same_scan(got, want)
    report = source.report()
    assert report["start_message"] == 140 and report["reconnections"] == 0
    assert report["revolutions_dropped"] == report["messages_lost"] == report["bad_messages"] == 0


@pytest.mark.slow
def test_the_map_from_the_emulator_equals_the_map_from_the_log(log, tmp_path, capsys):
    with emulator(log) as emu:
        code = main(["run", str(log / "log.yaml"), "--quiet", "--out", str(tmp_path / "live"),
                     "--set", "source.type=navtech", "--set", f"source.port={emu.port}",
                     "--set", f"source.max_scans={N_SCANS}", "--set", "source.when_behind=block"])
    assert code == 0, capsys.readouterr().err
    assert main(["run", str(log / "log.yaml"), "--quiet", "--out", str(tmp_path / "file"),
                 "--set", "source.poses=identity", "--set", "source.truth=null"]) == 0
    live, file = read_map_npz(tmp_path / "live" / "map.npz"), read_map_npz(tmp_path / "file" / "map.npz")
    np.testing.assert_array_equal(live.mean, file.mean)
    np.testing.assert_array_equal(live.observations, file.observations)
    record = json.loads((tmp_path / "live" / "run.json").read_text())
    assert record["reports"]["source"]["radar"] == f"127.0.0.1:{emu.port}"
    assert record["source"].startswith("navtech radar at")
    assert record["reports"]["source"]["revolutions_dropped_behind"] == 0
    assert record["latency_s"]["scans"] == N_SCANS


def test_sixteen_bit_bins_arrive_as_sent(log):
    replay = OxfordLog(log, 0.25)
    configuration = replay.configuration(high_precision=True)
    with Emulator(replay.rows(1), configuration, rate=0) as emu:
        received = list(navtech(emu.port, max_scans=1, db_per_count_16bit=0.5))
    expected = from_file(log, max_scans=1)[0]
    np.testing.assert_allclose(received[0].power, expected.power, rtol=1e-13)   # the same counts and scale


def test_sixteen_bit_counts_beyond_float64_at_their_scale_are_a_clear_error():
    """0.5 dB per count, right for 8-bit counts sent as 16-bit bins, puts a 16-bit count of
    6086 at 3043 dB: beyond what float64 holds with room for the detectors' window sums (before,
    inf power and an error that did not say why)."""
    counts = np.array([[0, 6085, 255]], dtype=np.uint16)
    np.testing.assert_allclose(counts_to_power(counts, 0.5, 0.5), 10.0 ** (counts * 0.05), rtol=1e-15)
    assert np.isfinite(counts_to_power(np.array([[65535]], dtype=np.uint16), 0.5, 0.5 / 256)).all()
    with pytest.raises(DataError, match=r"16-bit count of 6086 at db_per_count_16bit 0.5 is 3043 dB"):
        counts_to_power(np.array([[0, 6086]], dtype=np.uint16), 0.5, 0.5)


def test_a_dropped_connection_is_reconnected_and_only_whole_revolutions_pass(log):
    expected = from_file(log)
    middle_of_the_second = N_AZIMUTHS + N_AZIMUTHS // 2
    with emulator(log, faults=[Fault("drop", middle_of_the_second)]) as emu:
        source = navtech(emu.port, max_scans=N_SCANS - 2)
        received = list(source)
    report = source.report()
    assert report["reconnections"] == 1
    # the second revolution is cut by the drop, and its rest, which arrives on the new connection
    # (the emulator goes on where it was), is dropped too; the third is whole
    assert report["revolutions_dropped"] == 2
    stamps = [s.azimuth_timestamps_us[0] for s in received]
    assert stamps == [expected[0].azimuth_timestamps_us[0], expected[2].azimuth_timestamps_us[0]]
    assert_same_scan(received[1], expected[2])


def test_garbage_is_skipped_by_resynchronisation(log):
    expected = from_file(log)
    with emulator(log, faults=[Fault("garbage", 30), Fault("garbage", 250)]) as emu:
        source = navtech(emu.port, max_scans=N_SCANS)
        received = list(source)
    assert source.report()["bytes_skipped"] == 400
    assert len(received) == N_SCANS
    for got, want in zip(received, expected):
        assert_same_scan(got, want)


def test_a_truncated_message_costs_its_revolution_not_the_session(log):
    expected = from_file(log)
    with emulator(log, faults=[Fault("truncate", 150)]) as emu:
        source = navtech(emu.port, max_scans=N_SCANS - 1)
        received = list(source)
    report = source.report()
    assert report["revolutions_dropped"] == 1 and report["bad_messages"] >= 1 and report["reconnections"] == 0
    for got, want in zip(received, [expected[0], expected[2], expected[3]]):
        assert_same_scan(got, want)


def test_an_oversized_length_is_rejected_and_the_stream_goes_on(log):
    expected = from_file(log)
    with emulator(log, faults=[Fault("oversize", 120)]) as emu:
        source = navtech(emu.port, max_scans=N_SCANS)
        received = list(source)
    assert source.report()["bad_messages"] == 1
    for got, want in zip(received, expected):
        assert_same_scan(got, want)


def test_a_stall_hits_the_timeout_with_a_clear_message(log):
    with emulator(log, faults=[Fault("stall", 150)]) as emu:
        source = navtech(emu.port, read_timeout_s=0.4, reconnect_attempts=2)
        started = time.monotonic()
        with pytest.raises(DataError) as error:
            list(source)
        elapsed = time.monotonic() - started
    assert str(error.value) == (f"navtech 127.0.0.1:{emu.port}: no FFT data for 0.4 s (the radar stalled or "
                                "stopped streaming); gave up after 2 reconnections without FFT data")
    assert source.n_scans_yielded == 1 and source.report()["stalls"] == 3
    assert elapsed < 5.0


def test_a_radar_without_the_non_contour_start_gets_the_old_one(log):
    with emulator(log, non_contour=False) as emu:
        source = navtech(emu.port, max_scans=1)
        assert len(list(source)) == 1
    assert source.report()["start_message"] == 21


def test_nothing_listening_and_a_silent_server_are_clear_errors():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(DataError, match=rf"^navtech 127.0.0.1:{port}: cannot connect \("):
        navtech(port).describe()
    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen()
    accepted = []
    thread = threading.Thread(target=lambda: accepted.append(silent.accept()), daemon=True)
    thread.start()
    try:
        port = silent.getsockname()[1]
        with pytest.raises(DataError, match=rf"^navtech 127.0.0.1:{port}: no configuration message within 0.3 s"):
            navtech(port, read_timeout_s=0.3).describe()
    finally:
        silent.close()


@pytest.mark.parametrize("override, message", [
    ("port=0", "source.port: must be in [1, 65535]"),
    ("read_timeout_s=0", "source.read_timeout_s: must be in (0, 3600], got 0.0"),
    ("start=contoured", "source.start:"),
])
def test_bad_parameters_are_config_errors(log, tmp_path, capsys, override, message):
    code = main(["check", str(log / "log.yaml"), "--set", "source.type=navtech", "--set", f"source.{override}"])
    assert code == 1 and message in capsys.readouterr().err


@pytest.mark.slow
def test_the_emulate_command_serves_radarmap_run(log, tmp_path):
    env = dict(os.environ, RADARMAP_DISABLE_PLUGIN_AUTOLOAD="1", RADARMAP_PROGRESS="0")
    server = subprocess.Popen([sys.executable, "-m", "radarmap.cli", "emulate", str(log), "--port", "0",
                               "--rate", "0", "--repeat", "1"], stdout=subprocess.PIPE, text=True, env=env)
    try:
        first = server.stdout.readline()
        assert first.startswith("emulating a Navtech radar on 127.0.0.1:")
        port = int(first.split("127.0.0.1:")[1].split(":")[0])
        result = subprocess.run([sys.executable, "-m", "radarmap.cli", "run", str(log / "log.yaml"),
                                 "--out", str(tmp_path / "out"), "--set", "source.type=navtech",
                                 "--set", f"source.port={port}", "--set", "source.max_scans=2"],
                                capture_output=True, text=True, env=env, timeout=120)
        assert result.returncode == 0, result.stderr
        assert f"source    navtech radar at 127.0.0.1:{port}: {N_AZIMUTHS} azimuths" in result.stdout
        assert "processed 2 scans" in result.stdout
        assert "latency   median " in result.stdout and "over 2 scans" in result.stdout
    finally:
        server.terminate()
        server.wait(10)


def test_the_real_oxford_scans_round_trip(oxford_path):
    path = oxford_path
    replay = OxfordLog(path)
    expected = list(build({"type": "oxford", "path": str(path), "poses": "identity", "max_scans": 3}))
    with Emulator(replay.rows(1), replay.configuration(), rate=0) as emu:
        received = list(navtech(emu.port, max_scans=3))
    for got, want in zip(received, expected, strict=True):
        assert_same_scan(got, want)


def test_a_new_configuration_mid_stream_is_adopted_and_the_stream_restarted():
    """A radar that changes its range mid-revolution: the revolution begun is dropped, the next
    ones come with the new bin count, and the client starts the stream again."""
    from radarmap_plugins.navtech import codec
    from radarmap_plugins.navtech.codec import MessageType, RadarConfiguration

    def configuration(bins):
        return codec.encode_message(MessageType.CONFIGURATION, codec.encode_configuration(
            RadarConfiguration(azimuth_samples=4, bin_size_m=0.5, range_in_bins=bins, encoder_size=400,
                               rotation_hz=4.0, packet_rate=16)))

    def row(k, azimuth, bins):
        fft = codec.FftRow(k, azimuth, 1_700_000_000_000_000_000 + k * 62_500_000, np.full(bins, k % 200, np.uint8))
        return codec.encode_message(MessageType.FFT_DATA, codec.encode_fft(fft, high_precision=False))

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    starts = []

    def radar():
        connection, _ = server.accept()
        with connection:
            connection.sendall(configuration(8))
            starts.append(connection.recv(22))
            stream = [row(k, 100 * (k % 4), 8) for k in range(6)]           # one revolution and a half
            stream.append(configuration(5))
            stream += [row(k, 100 * (k % 4), 5) for k in range(6, 16)]      # its other half, two whole ones
            connection.sendall(b"".join(stream))
            starts.append(connection.recv(22))
            time.sleep(1.0)

    thread = threading.Thread(target=radar, daemon=True)
    thread.start()
    try:
        source = navtech(server.getsockname()[1], max_scans=3)
        scans = list(source)
    finally:
        server.close()
    assert [s.power.shape for s in scans] == [(4, 8), (4, 5), (4, 5)]
    assert source.report()["revolutions_dropped"] == 2      # the half begun, and its other half
    assert all(message[17] == MessageType.START_NON_CONTOUR_FFT_DATA for message in starts[:2])


# -- the revolution assembler, shared with the rosbag source -----------------------------------


def rows_of(encoders, n_bins=3):
    """Rows (encoder, timestamp_us, counts) for the assembler, each stamped 10 µs after the last."""
    return [(int(e), 1000 + 10 * k, np.full(n_bins, k % 256, np.uint8)) for k, e in enumerate(encoders)]


def test_the_tolerant_assembler_counts_what_it_drops():
    from radarmap_plugins.navtech.assembler import RevolutionAssembler

    assembler = RevolutionAssembler(4, 400)                 # azimuths at encoder 0, 100, 200, 300
    encoders = [200, 300,                                   # joined mid-turn: dropped
                0, 100, 100, 200, 300,                      # whole, with a duplicate row
                0, 200, 300,                                # one azimuth missing: dropped
                0, 100]                                     # cut off by abandon()
    passed = [r for row in rows_of(encoders) if (r := assembler.add(*row)) is not None]
    assembler.abandon()
    assert len(passed) == 1 and passed[0].missing == 0
    assert passed[0].encoders.tolist() == [0, 100, 200, 300] and passed[0].counts[:, 0].tolist() == [2, 3, 5, 6]
    tally = assembler.tally
    assert tally.revolutions_dropped + tally.partial_revolutions == 3 and tally.duplicate_rows == 1
    # with one azimuth allowed missing, the gappy revolution passes and its gap is counted
    lenient = RevolutionAssembler(4, 400, max_missing=1)
    passed = [r for row in rows_of(encoders) if (r := lenient.add(*row)) is not None]
    assert [r.indices.tolist() for r in passed] == [[0, 1, 2, 3], [0, 2, 3]]
    assert lenient.tally.azimuths_missing == 1 and passed[1].missing == 1


def test_the_strict_assembler_names_the_message_or_skips_its_revolution():
    from radarmap_plugins.navtech.assembler import RevolutionAssembler, RowFields

    def strict(**options):
        return RevolutionAssembler(4, 400, strict=True, fields=RowFields("azimuth", "stamp", "data"),
                                   where=lambda message, row: f"bag.db3: message {message}", **options)

    def assemble(assembler, encoders):
        out = []
        for message, (encoder, stamp, counts) in enumerate(rows_of(encoders)):
            out += assembler.add_message(message, np.array([encoder]), np.array([stamp]), counts[np.newaxis])
        return out + [r for r in [assembler.finish()] if r is not None]

    encoders = [0, 100, 200, 300, 0, 100, 100, 300, 0, 100, 200, 300]
    with pytest.raises(DataError, match=r"^bag\.db3: message 6: azimuth: encoder count 100 falls on azimuth 1, "
                                        r"already filled by encoder count 100 \(message 5\)"):
        assemble(strict(), encoders)
    # on_error: the message is reported and its revolution dropped, the others pass
    errors = []
    passed = assemble(strict(on_error=errors.append), encoders)
    assert [r.first_message for r in passed] == [0, 8] and len(errors) == 1 and "message 6" in str(errors[0])
    # a revolution with a gap between two wraps is dropped and counted; the last, cut short, is partial
    assembler = strict()
    passed = assemble(assembler, [0, 100, 200, 300, 0, 200, 300, 0, 100])
    tally = assembler.tally
    assert [r.first_message for r in passed] == [0]
    assert (tally.revolutions_dropped, tally.azimuths_missing_dropped, tally.first_dropped,
            tally.partial_revolutions) == (1, 1, (4, 6), 1)
    with pytest.raises(DataError, match=r"^bag\.db3: message 1: azimuth: encoder count 400 is not below the "
                                        r"encoder size 400"):
        assemble(strict(), [0, 400])


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """The car park's first 12 scans at full azimuth count, as `radarmap simulate` writes them."""
    folder = tmp_path_factory.mktemp("drive") / "carpark"
    assert main(["simulate", "--out", str(folder), "--set", "n_scans=12"]) == 0
    return folder


def test_a_moving_radar_is_mapped_live_from_its_own_scans(drive, tmp_path, capsys):
    """The emulator serves a simulated drive (the car park's first 12 scans, straight), the
    navtech source reads it and cfear gives the poses: the map scores within 0.02 ROC AUC of the
    file's with the true poses (measured 0.771 against 0.782), and the trajectory follows the
    true one (measured: at most 6.6 cm and 0.08 deg per frame)."""
    from radarmap.se2 import compose, inverse
    from radarmap.trajectory import read_tum
    from radarmap.trajectory_metrics import relative_errors

    with emulator(drive) as emu:
        code = main(["run", str(drive / "log.yaml"), "--quiet", "--out", str(tmp_path / "live"),
                     "--set", "source.type=navtech", "--set", f"source.port={emu.port}",
                     "--set", "source.max_scans=12", "--set", "source.when_behind=block",
                     "--set", "odometry.type=cfear", "--set", "odometry.z_min_db=20"])
    assert code == 0, capsys.readouterr().err
    assert main(["run", str(drive / "log.yaml"), "--quiet", "--out", str(tmp_path / "file"),
                 "--set", "output.exporters=[npz]"]) == 0
    live, file = (json.loads((tmp_path / name / "run.json").read_text()) for name in ("live", "file"))
    assert live["reports"]["odometry"]["degenerate"] == 0 and live["reports"]["odometry"]["cold_starts"] == 1
    # the live map against the log's ground truth (the navtech source has none: score it here),
    # moved into cfear's map frame: the first scan's mid-revolution pose, the true one's first
    from radarmap.mapio import move_truth, read_truth_npz, resample_truth
    from radarmap.metrics import evaluate
    estimate, truth = read_tum(tmp_path / "live" / "trajectory.tum"), read_tum(drive / "trajectory.tum")
    live_map = read_map_npz(tmp_path / "live" / "map.npz")
    moved = move_truth(resample_truth(read_truth_npz(drive / "truth.npz"), live_map.spec), truth.poses[0], live_map.spec)
    live_auc = evaluate(live_map, moved)["roc_auc"]
    assert live_auc > file["metrics"]["roc_auc"] - 0.02, (live_auc, file["metrics"]["roc_auc"])
    assert len(estimate) == len(truth) == 12
    pairs = np.column_stack([np.arange(11), np.arange(1, 12)])
    t_err, r_err = relative_errors(estimate.poses, compose(inverse(truth.poses[0]), truth.poses), pairs)
    assert t_err.max() < 0.15 and r_err.max() < 0.5, (t_err, r_err)


@pytest.mark.parametrize("arguments, message", [
    (["--keepalive-s", "nan"], "--keepalive-s: must be 0 (none) or positive seconds, got nan"),
    (["--keepalive-s", "-2"], "--keepalive-s: must be 0 (none) or positive seconds, got -2.0"),
    (["--rate", "nan"], "--rate: must be 0 or positive, got nan"),
    (["--fault", "garbage@5", "--fault", "oversize@5"], "--fault: message 5 has two faults; give one fault per message"),
])
def test_emulate_refuses_what_it_cannot_do(log, capsys, arguments, message):
    """A NaN keep-alive period was a busy loop of keep-alives, a negative one no keep-alive, a
    NaN rate rate 0; of two faults at one message one was dropped."""
    assert main(["emulate", str(log), *arguments]) == 1
    assert message in capsys.readouterr().err


def test_a_log_of_many_azimuths_a_second_is_served(tmp_path):
    """4000 azimuths at 20 Hz is a packet rate above the field's 16 bits: an internal error."""
    folder = tmp_path / "fast"
    assert main(["simulate", "--out", str(folder), "--set", "n_scans=2", "--set", "n_azimuths=4000",
                 "--set", "n_bins=20", "--set", "scan_rate_hz=20"]) == 0
    configuration = OxfordLog(folder, 0.175).configuration()
    assert configuration.packet_rate == 65535 and configuration.azimuth_samples == 4000
