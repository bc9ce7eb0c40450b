"""The pipeline: built from objects or from a config, observer hooks, errors, progress."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import sys
import types
from dataclasses import dataclass

import numpy as np
import pytest

import radarmap
from radarmap import BuildContext, DataError, GridSpec, PluginError, ScanSource, SourceParams, hookimpl
from radarmap.config import RawConfig
from radarmap.pipeline import Pipeline, build_pipeline
from radarmap.plugin_manager import PluginHost
from radarmap_plugins.observers.progress import ProgressLine, format_progress
from helpers import Observer

CONFIG = {
    "source": {"type": "simulator", "scene": "carpark", "n_scans": 3, "n_azimuths": 60, "n_bins": 100},
    "noise_model": "exponential",
    "detector": {"type": "fixed", "pfa": 1e-3},
    "likelihood": "fixed_pd",
    "filter": "binary_bayes",
    "grid": {"resolution_m": 0.5, "size_m": [40.0, 40.0]},
}


def test_a_pipeline_built_from_objects_without_yaml_or_plugins():
    grid = GridSpec(resolution_m=0.5, size_m=(40.0, 40.0))
    context = BuildContext(grid=grid, rng=np.random.default_rng(0))
    parts = {kind: radarmap.create(kind, CONFIG[kind], context=context)
             for kind in ("source", "noise_model", "detector", "likelihood", "filter")}
    pipeline = Pipeline(store=context.store, **parts)
    steps = list(pipeline.steps())
    assert [s.scan.index for s in steps] == [0, 1, 2]
    assert set(steps[0].timings_s) == {"source", "noise_model", "detector", "likelihood", "projection", "score", "filter"}
    summary = pipeline.run()
    assert summary.scans_processed == 3 and summary.scans_yielded == 3 and summary.error is None
    assert summary.cell_updates > 0 and summary.detections > 0
    assert pipeline.filter.map().observations.max() == 6      # steps() then run(): six scans in all


def test_observers_see_the_run_in_order():
    calls = []
    observer = types.ModuleType("recorder")
    observer.radarmap_run_started = hookimpl(lambda info: calls.append(("start", info.config["seed"])))
    observer.radarmap_scan_done = hookimpl(lambda step: calls.append(("scan", step.scan.index)))
    observer.radarmap_run_finished = hookimpl(lambda summary: calls.append(("end", summary.scans_processed)))
    host = PluginHost(load_entrypoints=False, plugins=[observer])
    build_pipeline(RawConfig(dict(CONFIG, seed=4), None, "t"), host=host).pipeline.run()
    assert calls == [("start", 4), ("scan", 0), ("scan", 1), ("scan", 2), ("end", 3)]


def test_an_observer_that_raises_is_named():
    observer = types.ModuleType("faulty_viewer")

    def fail(step):
        raise KeyError("window")

    observer.radarmap_scan_done = hookimpl(fail)
    host = PluginHost(load_entrypoints=False, plugins=[observer])
    pipeline = build_pipeline(RawConfig(CONFIG, None, "t"), host=host).pipeline
    with pytest.raises(PluginError, match=r"plugin 'faulty_viewer' .*observer radarmap_scan_done raised KeyError"):
        pipeline.run()
    assert pipeline.summary.error is not None


def test_an_observer_failing_at_the_end_neither_hides_the_runs_error_nor_keeps_the_others_untold():
    """A plugin hook raising in run_finished: every observer component is still told the run
    ended (a recording closed), and a run that failed reports its own error, the hook's as a note."""
    flaky = types.ModuleType("flaky_observer")

    def fail(summary):
        raise RuntimeError("flaky")

    flaky.radarmap_run_finished = hookimpl(fail)
    host = PluginHost(load_entrypoints=False, plugins=[flaky])

    class Recorder:
        name = "recorder"
        finished = False

        def run_started(self, info):
            pass

        def scan_done(self, step):
            if step.scan.index == 1:
                raise KeyboardInterrupt                   # the run's own failure

        def run_finished(self, summary):
            Recorder.finished = True

    pipeline = build_pipeline(RawConfig(CONFIG, None, "t"), host=host).pipeline
    pipeline.observers = [Recorder()]
    with pytest.raises(KeyboardInterrupt) as info:
        pipeline.run()
    assert Recorder.finished
    assert any("observer radarmap_run_finished raised RuntimeError: flaky" in note for note in info.value.__notes__)
    # a run that did not fail: the hook's error is the one raised, after every observer was told
    Recorder.finished = False
    pipeline = build_pipeline(RawConfig(dict(CONFIG, source={**CONFIG["source"], "n_scans": 1}), None, "t"),
                              host=host).pipeline
    pipeline.observers = [Recorder()]
    with pytest.raises(PluginError, match="flaky"):
        pipeline.run()
    assert Recorder.finished


class NaNSource(ScanSource):
    name = "nan_source"

    @dataclass(frozen=True)
    class Params(SourceParams):
        pass

    def _scans(self):
        power = np.ones((4, 10))
        yield radarmap.Scan(power, np.zeros(4), 1.0, 0, radarmap.Pose2D(), index=0, label="log.bin scan 0")
        power[1, 3] = np.nan
        yield radarmap.Scan(power, np.zeros(4), 1.0, 1, radarmap.Pose2D(), index=1, label="log.bin scan 1")


class BuggyDetector:
    name = "buggy"

    @dataclass(frozen=True)
    class Params:
        pass

    pfa = 1e-3

    def __init__(self, params, *, context):
        pass

    def detect(self, power):
        return power[10_000]

    def pd(self, snr, detections=None):
        return snr


def host_with(**hooks):
    module = types.ModuleType("extra")
    for name, classes in hooks.items():
        setattr(module, name, hookimpl(lambda classes=classes: classes))
    return PluginHost(load_entrypoints=False, plugins=[module])


def test_bad_data_from_a_source_names_the_scan():
    host = host_with(radarmap_sources=[NaNSource])
    pipeline = build_pipeline(RawConfig(dict(CONFIG, source="nan_source"), None, "t"), host=host).pipeline
    with pytest.raises(DataError, match=r"^log\.bin scan 1: power is nan at azimuth 1, bin 3"):
        pipeline.run()
    assert pipeline.summary.scans_processed == 1


def test_a_component_bug_names_the_stage_component_and_scan():
    host = host_with(radarmap_detectors=[BuggyDetector])
    pipeline = build_pipeline(RawConfig(dict(CONFIG, detector="buggy"), None, "t"), host=host).pipeline
    with pytest.raises(PluginError, match=r"detector 'buggy' failed on simulated carpark scan 0: IndexError"):
        pipeline.run()


def test_random_streams_are_per_slot():
    """Adding an exporter or changing the filter leaves the source's random numbers alone."""
    def first_scan(config):
        return next(iter(build_pipeline(RawConfig(config, None, "t")).pipeline.source)).power

    base = first_scan(CONFIG)
    assert np.array_equal(base, first_scan(dict(CONFIG, output={"exporters": ["npz"]})))
    assert np.array_equal(base, first_scan(dict(CONFIG, filter={"type": "binary_bayes", "clamp_min": None})))
    assert not np.array_equal(base, first_scan(dict(CONFIG, seed=1)))


def test_progress_line():
    assert format_progress(12, 198, 1.5) == "scan 12/198  8.0 scans/s  0:23 left"
    assert format_progress(3, None, 1.0) == "scan 3  3.0 scans/s"

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    stream = Terminal()
    line = ProgressLine(10, stream)
    line.start -= 10.0                # as if the run had been going for 10 s
    for _ in range(10):
        line.update()
    line.close()
    text = stream.getvalue()
    assert text.startswith("\rscan 1/10") and text.endswith("\n") and "scan 10/10" in text


def test_a_resumed_runs_progress_counts_on_from_the_scans_mapped_before():
    """It started again at 1 against the whole log's count, and the rate and the time left
    were of the wrong scans."""
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    assert format_progress(8, 8, 2.0, first=4) == "scan 8/8  2.0 scans/s  0:00 left"
    assert format_progress(6, 8, 2.0, first=4) == "scan 6/8  1.0 scans/s  0:02 left"
    stream = Terminal()
    line = ProgressLine(8, stream, done=4)
    line.start -= 10.0
    for _ in range(4):
        line.update()
    line.close()
    assert stream.getvalue().startswith("\rscan 5/8") and "scan 8/8" in stream.getvalue()


def test_the_console_shows_a_live_runs_latency_where_no_progress_line_does(monkeypatch, capsys):
    """With standard output on a terminal and standard error in a file, the latency was shown
    nowhere until the end (the console printed it only off a terminal, the progress line only on one)."""
    from radarmap.cli import _Console

    class Stream(io.StringIO):
        def __init__(self, tty):
            super().__init__()
            self.tty = tty

        def isatty(self):
            return self.tty

    step = type("Step", (), {"latency_s": 0.25, "scan": type("S", (), {"index": 3})()})()
    monkeypatch.delenv("RADARMAP_PROGRESS", raising=False)
    for stdout_tty, stderr_tty, shown in [(True, False, True), (False, False, True), (False, True, False),
                                          (True, True, False)]:
        out = Stream(stdout_tty)
        monkeypatch.setattr(sys, "stdout", out)
        monkeypatch.setattr(sys, "stderr", Stream(stderr_tty))
        _Console("c", None).scan_done(step)
        assert ("live      scan 3: latency 0.250 s" in out.getvalue()) == shown, (stdout_tty, stderr_tty)
    monkeypatch.setenv("RADARMAP_PROGRESS", "0")
    out = Stream(True)
    monkeypatch.setattr(sys, "stdout", out)
    monkeypatch.setattr(sys, "stderr", Stream(True))
    _Console("c", None).scan_done(step)
    assert "live      scan 3" in out.getvalue()


def test_an_observer_cannot_write_into_the_step_it_is_shown(tmp_path):
    """Its arrays were writable: an observer nudging the azimuths in place changed the map (the
    simulator hands every scan its one azimuth array and simulates the next scans with it)."""
    import radarmap

    seen = []

    class Nudger(Observer):
        name = "nudger"

        def scan_done(self, step):
            seen.append([(item.name, getattr(part, item.name).flags.writeable)
                         for part in (step.scan, step.detections, step.likelihoods, step.measurements)
                         for item in dataclasses.fields(part) if isinstance(getattr(part, item.name), np.ndarray)])
            step.scan.azimuths_rad[:] += 0.01

    small = ["source.n_scans=2", "source.n_azimuths=60", "source.n_bins=200", "output.exporters=[]"]
    with pytest.raises(radarmap.PluginError, match="observer 'nudger': scan_done raised ValueError: .*read-only"):
        radarmap.run("default", overrides=small, out=tmp_path / "a", observers=[Nudger()])
    assert seen and not any(writeable for name, writeable in seen[0]), seen[0]
    assert {"power", "azimuths_rad", "mask", "theta_d", "cells"} <= {name for name, _ in seen[0]}

    class Trier(Nudger):                             # tries to write, is refused, and lets the run go on
        def scan_done(self, step):
            with contextlib.suppress(ValueError):
                step.scan.azimuths_rad[:] += 0.01
            with contextlib.suppress(ValueError):
                step.detections.mask[...] = False

    tried = radarmap.run("default", overrides=small, out=tmp_path / "b", observers=[Trier()]).occupancy_map
    plain = radarmap.run("default", overrides=small, out=tmp_path / "c").occupancy_map
    np.testing.assert_array_equal(tried.mean, plain.mean)
    np.testing.assert_array_equal(tried.observations, plain.observations)


def test_the_hooks_and_observers_told_of_a_start_that_failed_are_told_of_its_end(tmp_path):
    """Only the observer components were: a plugin's hooks that had seen the start never saw
    the end (the progress line's state leaked the same way), and an observer after the failing
    one is told of neither."""
    import radarmap
    from radarmap import hookimpl
    from radarmap.plugin_manager import PluginHost

    calls = []
    plugin = types.ModuleType("recorder_plugin")
    plugin.radarmap_run_started = hookimpl(lambda info: calls.append("hook started"))
    plugin.radarmap_run_finished = hookimpl(lambda info, summary: calls.append(f"hook finished: {summary.error}"))

    class Component(Observer):
        def __init__(self, name, fail=False):
            self.name, self.fail = name, fail

        def run_started(self, info):
            if self.fail:
                raise RuntimeError("no display")
            calls.append(f"{self.name} started")

        def run_finished(self, summary):
            calls.append(f"{self.name} finished")

    with pytest.raises(radarmap.PluginError, match="observer 'b': run_started raised RuntimeError: no display"):
        radarmap.run("default", overrides=["source.n_scans=2", "source.n_azimuths=60", "output.exporters=[]"],
                     out=tmp_path, host=PluginHost(plugins=[plugin]),
                     observers=[Component("a"), Component("b", fail=True), Component("c")])
    assert calls == ["hook started", "a started",
                     "hook finished: observer 'b': run_started raised RuntimeError: no display", "a finished"]


def test_an_observer_object_given_twice_is_refused(tmp_path):
    """It was told of every event twice (the config refuses an observer listed twice)."""
    import radarmap

    counter = Observer()
    with pytest.raises(radarmap.ConfigError, match="observers: one observer object is given twice"):
        radarmap.run("default", overrides=["source.n_scans=1", "output.exporters=[]"], out=tmp_path,
                     observers=[counter, counter])
