"""The live navtech source keeps up with a radar faster than the pipeline: its reader thread,
the bounded queue of revolutions (drop_oldest / block), each scan's latency, and a clean stop
at ``max_scans``, on Ctrl-C and on errors. No test asserts how fast the code runs: the latency
bounds are stated relative to the processing time measured in the same run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import radarmap
import yaml
from radarmap import BuildContext, ConfigError, DataError, GridSpec, create, read_config
from radarmap.cli import main
from radarmap.pipeline import Latencies, build_pipeline
from radarmap.run import execute
from radarmap_plugins.navtech.emulator import Emulator, OxfordLog
from radarmap_plugins.navtech.source import RevolutionQueue
from radarmap_plugins.observers.progress import format_progress

N_SCANS = 8                          # the log; the emulator replays it forever
PERIOD_S = 0.25                      # the simulator's 4 Hz
ENV = dict(os.environ, RADARMAP_DISABLE_PLUGIN_AUTOLOAD="1", RADARMAP_PROGRESS="0")


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    folder = tmp_path_factory.mktemp("live") / "carpark"
    assert main(["simulate", "--out", str(folder), "--set", f"n_scans={N_SCANS}"]) == 0
    return folder


def real_time_emulator(path, *, rate: float = 1.0) -> Emulator:
    """The server ``radarmap emulate --rate 1`` runs, in this process (to count its stops)."""
    replay = OxfordLog(path, yaml.safe_load((path / "log.yaml").read_text())["source"]["resolution_m"])
    return Emulator(replay.rows(0), replay.configuration(), rate=rate, keepalive_s=0.2)


def navtech(port: int, **extra):
    return create("source", {"type": "navtech", "port": port, "read_timeout_s": 1.0, "backoff_s": 0.05, **extra},
                  context=BuildContext(GridSpec(), np.random.default_rng(0)))


def readers_alive() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("navtech-reader")]


def wait_for(condition, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def assert_stopped_cleanly(emu: Emulator) -> None:
    """Stop (22) received once, the connection closed, the reader thread joined."""
    assert wait_for(lambda: emu.stops_received == 1 and not emu.clients), (emu.stops_received, emu.clients)
    assert readers_alive() == []


# -- the queue, without sockets ----------------------------------------------------------------


def test_drop_oldest_keeps_the_newest_and_counts_what_it_drops():
    queue = RevolutionQueue(2, "drop_oldest")
    assert all(queue.put(k) for k in range(5))
    assert (queue.dropped, queue.peak, len(queue)) == (3, 2, 2)
    assert [queue.get(), queue.get()] == [3, 4]
    queue.finish()
    assert queue.get() is None


def test_block_waits_for_room_and_loses_nothing():
    queue = RevolutionQueue(1, "block")
    queue.put("first")
    done = threading.Event()
    producer = threading.Thread(target=lambda: (queue.put("second"), done.set()), daemon=True)
    producer.start()
    assert not done.wait(0.3)                   # full: the producer waits
    assert queue.get() == "first"
    assert done.wait(5)
    assert queue.get() == "second" and queue.dropped == 0 and queue.peak == 1
    producer.join(5)


def test_stop_releases_a_waiting_producer_and_discards_the_rest():
    queue = RevolutionQueue(1, "block")
    queue.put(0)
    result = []
    producer = threading.Thread(target=lambda: result.append(queue.put(1)), daemon=True)
    producer.start()
    queue.stop()
    producer.join(5)
    assert result == [False] and len(queue) == 0
    assert not queue.put(2)                     # after stop, nothing is queued


def test_the_producers_error_comes_after_the_items_queued_before_it():
    queue = RevolutionQueue(3, "drop_oldest")
    error = DataError("navtech 127.0.0.1:1: gave up")
    queue.put("a")
    queue.finish(error)
    assert queue.get() == "a"
    with pytest.raises(DataError) as raised:
        queue.get()
    assert raised.value is error


def test_latencies_keep_a_bounded_window_for_the_median():
    latencies = Latencies(keep=3)
    assert latencies.summary() is None
    for value in (1.0, 2.0, 9.0, 3.0):
        latencies.add(value)
    # the window holds the latest three (9, 3, 2): median 3; count and maximum cover all four
    assert latencies.summary() == {"scans": 4, "median": 3.0, "max": 9.0}
    assert latencies.latest_s == 3.0


def test_the_progress_line_shows_the_latest_latency():
    assert format_progress(8, None, 2.0, latency_s=0.4213) == "scan 8  4.0 scans/s  latency 0.42 s"
    assert format_progress(8, 16, 2.0) == "scan 8/16  4.0 scans/s  0:02 left"


@pytest.mark.parametrize("extra, message", [
    ({"queue_revolutions": 0}, "source.queue_revolutions: must be in [1, 64], got 0"),
    ({"queue_revolutions": 65}, "source.queue_revolutions: must be in [1, 64], got 65"),
    ({"when_behind": "newest"}, "source.when_behind: unknown value 'newest'; expected one of drop_oldest, block"),
])
def test_bad_queue_parameters_are_config_errors(extra, message):
    with pytest.raises(ConfigError) as error:
        navtech(1, **extra)
    assert str(error.value) == message


def test_a_log_has_no_latency(tmp_path):
    report = radarmap.run("default", overrides=["source.n_scans=2", "source.n_azimuths=60", "source.n_bins=100",
                                                "output.exporters=[npz]"], out=tmp_path)
    assert report.record["latency_s"] is None


# -- against the emulator at real time -------------------------------------------------------


def test_max_scans_stops_the_reader_and_the_stream(log):
    with real_time_emulator(log) as emu:
        source = navtech(emu.port, max_scans=3)
        before = time.monotonic()
        scans = list(source)
        assert_stopped_cleanly(emu)
    received = [s.received_monotonic_s for s in scans]
    assert len(scans) == 3 and before < received[0] < received[1] < received[2] <= time.monotonic()
    assert source.report()["queue_peak_revolutions"] <= 2


def test_closing_the_generator_stops_the_reader_and_the_stream(log):
    with real_time_emulator(log) as emu:
        source = navtech(emu.port)
        scans = iter(source)
        next(scans)
        assert len(readers_alive()) == 1
        scans.close()                           # as a consumer that breaks out of its loop
        assert_stopped_cleanly(emu)


def test_ctrl_c_in_the_pipeline_stops_the_reader_and_the_stream(log, tmp_path):
    class Interrupt:
        name = "interrupt"

        def run_started(self, info):
            pass

        def scan_done(self, step):
            if step.scan.index == 1:
                raise KeyboardInterrupt

        def run_finished(self, summary):
            pass

    with real_time_emulator(log) as emu:
        with pytest.raises(KeyboardInterrupt):
            radarmap.run(log / "log.yaml", overrides=["source.type=navtech", f"source.port={emu.port}"],
                         out=tmp_path, observers=[Interrupt()])
        assert_stopped_cleanly(emu)


def test_a_consumer_slower_than_the_read_timeout_is_no_stall_in_block_mode(log):
    """With ``block`` the reader waits for room; that wait is not the radar stalling."""
    with real_time_emulator(log, rate=0) as emu:
        source = navtech(emu.port, when_behind="block", queue_revolutions=1, read_timeout_s=0.3, max_scans=3)
        scans = []
        for scan in source:
            scans.append(scan)
            time.sleep(0.8)
    report = source.report()
    assert (report["stalls"], report["reconnections"], report["revolutions_dropped_behind"]) == (0, 0, 0)
    stamps = [s.timestamp_us for s in scans]
    assert np.allclose(np.diff(stamps), 1e6 * PERIOD_S, rtol=0.05)     # consecutive revolutions


def test_an_error_in_the_reader_reaches_the_consumer_after_the_queued_scans(log):
    replay = OxfordLog(log, yaml.safe_load((log / "log.yaml").read_text())["source"]["resolution_m"])
    with Emulator(replay.rows(1), replay.configuration(), rate=0) as emu:     # closes after one pass
        source = navtech(emu.port, reconnect_attempts=1)
        with pytest.raises(DataError) as error:
            list(source)
    assert str(error.value).startswith(f"navtech 127.0.0.1:{emu.port}: cannot connect (")
    assert str(error.value).endswith("); gave up after 1 reconnections without FFT data")
    assert 1 <= source.n_scans_yielded <= N_SCANS and readers_alive() == []


@pytest.mark.slow
def test_a_pipeline_slower_than_the_radar_keeps_up_by_dropping_the_oldest(log, tmp_path):
    """``radarmap emulate --rate 1`` and a filter that takes 0.5 s more per scan than it does:
    about 20 s at 4 Hz. Every latency is below the scan's processing time plus two revolution
    periods (two queued revolutions; plus the spread of the emulator's delivery times, which
    a loaded machine delays), every revolution skipped is counted, the queue never holds more
    than two, and the stream stops cleanly at max_scans."""
    delay_s, max_scans, queue_revolutions = 0.5, 28, 2
    server = subprocess.Popen([sys.executable, "-m", "radarmap.cli", "emulate", str(log), "--port", "0",
                               "--rate", "1", "--repeat", "0"], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        port = int(server.stdout.readline().split("127.0.0.1:")[1].split(":")[0])
        config = read_config(log / "log.yaml", ["source.type=navtech", f"source.port={port}",
                                                f"source.max_scans={max_scans}",
                                                f"source.queue_revolutions={queue_revolutions}"])
        steps = []

        class Record:
            name = "record"

            def run_started(self, info):
                pass

            def scan_done(self, step):
                scan = step.scan
                steps.append((scan.timestamp_us, step.latency_s, sum(step.timings_s.values()),
                              scan.received_monotonic_s - 1e-6 * scan.azimuth_timestamps_us[-1]))

            def run_finished(self, summary):
                pass

        assembly = build_pipeline(config, output_dir=tmp_path, observers=[Record()])
        pipeline = assembly.pipeline
        update = pipeline.filter.update

        def slow_update(measurements):
            time.sleep(delay_s)                 # a filter slower than the radar
            return update(measurements)

        pipeline.filter.update = slow_update
        report = execute(assembly)
        assert readers_alive() == [] and pipeline.source._session is None
    finally:
        server.terminate()
        server.wait(10)

    record = json.loads((tmp_path / "run.json").read_text())
    stamps_us, latencies_s, processing_s, delivery_s = (np.array(column) for column in zip(*steps))
    assert len(steps) == max_scans == record["latency_s"]["scans"]
    queued_s = latencies_s - processing_s      # time in the queue before the scan's processing began
    jitter_s = delivery_s.max() - delivery_s.min()      # arrival against the radar's clock, at rate 1
    print(f"latency median {np.median(latencies_s):.3f} s, max {latencies_s.max():.3f} s; processing median "
          f"{np.median(processing_s):.3f} s; queued max {queued_s.max():.3f} s; delivery jitter "
          f"{jitter_s:.3f} s; dropped {record['reports']['source']['revolutions_dropped_behind']}")
    assert np.all(latencies_s < processing_s + 2 * PERIOD_S + jitter_s)
    assert np.all(latencies_s > 0)
    source = record["reports"]["source"]
    assert source["queue_peak_revolutions"] <= queue_revolutions
    # every revolution skipped between two mapped ones was counted as dropped behind
    assert np.all(np.diff(stamps_us) > 0)
    skipped = int(np.sum(np.round(np.diff(stamps_us) / (1e6 * PERIOD_S)) - 1))
    assert skipped > 0 and source["revolutions_dropped_behind"] >= skipped
    assert source["revolutions_dropped_behind"] <= skipped + 4      # and the few after the last
    assert record["latency_s"]["max"] == pytest.approx(latencies_s.max(), abs=1e-6)
    assert record["latency_s"]["median"] == pytest.approx(np.median(latencies_s), abs=1e-6)
    assert report.record["reports"]["source"]["revolutions_dropped"] <= 1          # the one joined mid-turn


@pytest.mark.slow
def test_ctrl_c_stops_radarmap_run_cleanly(log, tmp_path):
    """SIGINT to ``radarmap run`` mapping a real-time radar: exit 130, stop sent, socket closed."""
    with real_time_emulator(log) as emu:
        run = subprocess.Popen([sys.executable, "-m", "radarmap.cli", "run", str(log / "log.yaml"),
                                "--out", str(tmp_path / "out"), "--set", "source.type=navtech",
                                "--set", f"source.port={emu.port}"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                               # a child inherits an ignored SIGINT (as a shell's background job has
                               # it, and as an earlier test may leave this worker): give it Ctrl-C's own
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        try:
            for line in run.stdout:                 # the console's first latency line: mapping live
                if line.startswith("live      scan"):
                    break
            assert emu.clients, "radarmap run is not connected"
            run.send_signal(signal.SIGINT)
            _, err = run.communicate(timeout=60)
        finally:
            if run.poll() is None:
                run.kill()
        assert run.returncode == 130, err
        assert "radarmap: interrupted" in err
        assert wait_for(lambda: emu.stops_received == 1 and not emu.clients), (emu.stops_received, emu.clients)
