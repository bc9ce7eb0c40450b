"""Checkpoint and resume: a resumed run ends with the map of an uninterrupted one."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import radarmap
from radarmap.checkpoint import CHECKPOINT_FILE, read_checkpoint, restore, write_checkpoint
from radarmap.cli import main
from radarmap.mapio import read_map_npz
from radarmap.pipeline import build_pipeline
from helpers import Observer

N_SCANS = 7
SMALL = [f"source.n_scans={N_SCANS}", "source.n_azimuths=60", "source.n_bins=240", "grid.resolution_m=0.5",
         "detector.type=os", "likelihood.type=swerling1"]
FILTERS = {
    "particle, paired": ["filter.type=particle", "filter.n_particles=20"],
    "particle, full": ["filter.type=particle", "filter.n_particles=10", "filter.mixing=full",
                       "filter.n_likelihood_samples=4"],
    "moment": ["filter.type=moment"],
    "evidential": ["filter.type=evidential"],
    "binary_bayes, adapted Pfa": ["filter.type=binary_bayes", "likelihood.pfa_uncertainty=0.5",
                                  "likelihood.adapt_pfa=true"],
}


class Interrupted(Exception):
    pass


def config_of(overrides):
    return radarmap.read_config("default", [*SMALL, *overrides, "output.exporters=[npz]"])


@pytest.mark.parametrize("name", FILTERS)
def test_resuming_gives_the_map_of_an_uninterrupted_run(tmp_path, name):
    config = config_of(FILTERS[name])
    whole = radarmap.run(config, out=tmp_path / "whole")

    # the first run saves a checkpoint after scan 3 and is stopped after scan 5
    first = build_pipeline(config, output_dir=tmp_path / "cut")
    pipeline = first.pipeline

    def step_done(step):
        if pipeline.summary.scans_processed == 3:
            write_checkpoint(tmp_path / CHECKPOINT_FILE, pipeline, config, None)
        if pipeline.summary.scans_processed == 5:
            raise Interrupted

    with pytest.raises(Interrupted):
        pipeline.run(after_step=step_done)

    checkpoint = read_checkpoint(tmp_path / CHECKPOINT_FILE)
    assert checkpoint.scans_yielded == 3 and checkpoint.summary.scans_processed == 3
    resumed = radarmap.run(resume=checkpoint, out=tmp_path / "resumed")
    np.testing.assert_array_equal(resumed.occupancy_map.mean, whole.occupancy_map.mean)
    np.testing.assert_array_equal(resumed.occupancy_map.variance, whole.occupancy_map.variance)
    np.testing.assert_array_equal(resumed.occupancy_map.observations, whole.occupancy_map.observations)
    assert resumed.record["scans"]["processed"] == N_SCANS
    assert resumed.record["detections"] == whole.record["detections"]
    assert resumed.record["cell_updates"] == whole.record["cell_updates"]
    assert resumed.record["resumed_after_scans"] == 3
    # the predictive score goes on from the checkpoint's: the same as without the interruption
    assert resumed.record["predictive_score"] == whole.record["predictive_score"]
    assert whole.record["predictive_score"]["scans_scored"] == N_SCANS - whole.record["predictive_score"]["warm_up_scans"]


def test_a_restored_pipeline_holds_the_same_particles_and_random_state(tmp_path):
    config = config_of(FILTERS["particle, paired"])
    a = build_pipeline(config, output_dir=tmp_path).pipeline
    for _ in zip(range(2), a.steps()):
        pass
    write_checkpoint(tmp_path / CHECKPOINT_FILE, a, config, None)
    b = build_pipeline(config, output_dir=tmp_path).pipeline
    restore(b, read_checkpoint(tmp_path / CHECKPOINT_FILE))
    np.testing.assert_array_equal(a.filter.particles, b.filter.particles)
    np.testing.assert_array_equal(a.filter.weights, b.filter.weights)
    assert a.filter.rng.random() == b.filter.rng.random()


def test_a_live_runs_latencies_so_far_are_resumed(tmp_path):
    """run.json's latency figures cover the whole run, not only the scans after a resume (before,
    a checkpoint did not keep them). The latencies kept for the median are a ring: four of the
    six added here, kept in the order they were written."""
    config = config_of(FILTERS["moment"])
    a = build_pipeline(config, output_dir=tmp_path).pipeline
    steps = a.steps()
    for _ in zip(range(2), steps):
        pass
    a.latencies.keep = 4
    for latency_s in (0.31, 0.12, 0.55, 0.20, 0.18, 0.40):   # as a live source's scans would add them
        a.latencies.add(latency_s)
    write_checkpoint(tmp_path / CHECKPOINT_FILE, a, config, None)
    checkpoint = read_checkpoint(tmp_path / CHECKPOINT_FILE)
    b = build_pipeline(config, output_dir=tmp_path).pipeline
    b.latencies.keep = 4
    restore(b, checkpoint)
    assert b.latencies.summary() == a.latencies.summary() == {"scans": 6, "median": 0.3, "max": 0.55}
    assert b.latencies.latest_s == 0.40
    b.latencies.add(0.90)                                      # replaces the oldest kept, 0.55
    assert b.latencies.summary() == {"scans": 7, "median": 0.3, "max": 0.9}
    report = radarmap.run(resume=checkpoint, out=tmp_path / "resumed")
    assert report.record["latency_s"] == {"scans": 6, "median": 0.3, "max": 0.55}
    # kept fewer on the way back: the latest, and the next value replaces the oldest of them
    c = build_pipeline(config, output_dir=tmp_path).pipeline
    c.latencies.keep = 3
    restore(c, checkpoint)
    assert sorted(c.latencies._values) == [0.18, 0.20, 0.40]
    c.latencies.add(0.50)                                      # replaces 0.20, the oldest of the three
    assert sorted(c.latencies._values) == [0.18, 0.40, 0.50]


def test_a_resumed_run_does_not_overwrite_another_runs_checkpoint(tmp_path):
    """Resuming the run of folder A into folder B, which holds the checkpoint of another
    interrupted run, is refused (before, B's state was overwritten and then deleted); resuming
    A in place is not."""
    config = config_of(FILTERS["moment"])
    pipeline = build_pipeline(config, output_dir=tmp_path).pipeline
    for _ in zip(range(2), pipeline.steps()):
        pass
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    write_checkpoint(tmp_path / "a" / CHECKPOINT_FILE, pipeline, config, None)
    (tmp_path / "b" / CHECKPOINT_FILE).write_bytes(b"another run's state")
    with pytest.raises(radarmap.DataError, match=r"b: holds checkpoint\.npz, the state of an interrupted run"):
        radarmap.run(resume=tmp_path / "a", out=tmp_path / "b")
    assert (tmp_path / "b" / CHECKPOINT_FILE).read_bytes() == b"another run's state"
    report = radarmap.run(resume=tmp_path / "a")
    assert report.record["resumed_after_scans"] == 2 and not (tmp_path / "a" / CHECKPOINT_FILE).exists()


@pytest.mark.slow
def test_the_cli_resumes_a_run_that_failed_on_a_bad_scan(tmp_path, capsys):
    log = tmp_path / "log"
    assert main(["simulate", "--out", str(log), "--set", f"n_scans={N_SCANS}", "--set", "n_azimuths=60",
                 "--set", "n_bins=240"]) == 0
    pngs = sorted((log / "radar").glob("*.png"))
    good = pngs[5].read_bytes()
    pngs[5].write_bytes(good[:100])
    out, whole = tmp_path / "out", tmp_path / "whole"
    assert main(["run", str(log / "log.yaml"), "--quiet", "--out", str(out), "--checkpoint-every", "2"]) == 1
    assert "cannot decode PNG" in capsys.readouterr().err
    assert read_checkpoint(out / CHECKPOINT_FILE).scans_yielded == 4
    # a fresh run into the folder would overwrite that state, or leave it to be resumed over its
    # own outputs later: refused before any work (before, it ran, and the checkpoint stayed)
    assert main(["run", str(log / "log.yaml"), "--quiet", "--out", str(out)]) == 1
    assert (f"{out}: holds checkpoint.npz, the state of an interrupted run; go on with it "
            f"(radarmap run --resume {out}), or remove the file") in capsys.readouterr().err
    assert read_checkpoint(out / CHECKPOINT_FILE).scans_yielded == 4 and not (out / "map.npz").exists()
    pngs[5].write_bytes(good)
    assert main(["run", "--resume", str(out)]) == 0
    assert "resume    after scan 4 of the checkpoint" in capsys.readouterr().out
    assert not (out / CHECKPOINT_FILE).exists()                  # the run is complete
    assert main(["run", str(log / "log.yaml"), "--quiet", "--out", str(whole)]) == 0
    np.testing.assert_array_equal(read_map_npz(out / "map.npz").mean, read_map_npz(whole / "map.npz").mean)
    record = json.loads((out / "run.json").read_text())
    assert record["scans"]["processed"] == N_SCANS and record["resumed_after_scans"] == 4


@pytest.mark.slow
def test_a_kill_while_writing_a_checkpoint_leaves_the_previous_one(tmp_path):
    """A process killed (SIGKILL) in the middle of writing its second checkpoint."""
    overrides = [*SMALL, *FILTERS["moment"], "output.exporters=[npz]"]
    config = config_of(FILTERS["moment"])
    script = tmp_path / "writer.py"
    script.write_text(textwrap.dedent(f"""
        import sys, time
        import numpy as np
        import radarmap
        from radarmap import checkpoint
        from radarmap.pipeline import build_pipeline

        config = radarmap.read_config("default", {overrides!r})
        pipeline = build_pipeline(config, output_dir={str(tmp_path)!r}).pipeline
        steps = pipeline.steps()
        next(steps)
        path = checkpoint.Path({str(tmp_path / CHECKPOINT_FILE)!r})
        checkpoint.write_checkpoint(path, pipeline, config, None)
        next(steps)

        def stuck(handle, **arrays):        # half of the file, then wait to be killed
            handle.write(b"PK" + bytes(5000))
            handle.flush()
            print("writing", flush=True)
            time.sleep(60)

        checkpoint.np.savez = stuck
        checkpoint.write_checkpoint(path, pipeline, config, None)
    """))
    child = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline() == "writing\n"
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(f".{CHECKPOINT_FILE}.")]
    assert len(leftovers) == 1                            # the half-written file is beside, not in place
    checkpoint = read_checkpoint(tmp_path / CHECKPOINT_FILE)
    assert checkpoint.scans_yielded == 1
    whole = radarmap.run(config, out=tmp_path / "whole")
    resumed = radarmap.run(resume=checkpoint, out=tmp_path / "resumed")
    np.testing.assert_array_equal(resumed.occupancy_map.mean, whole.occupancy_map.mean)


@pytest.mark.parametrize("argv, message", [
    (["run", "default", "--resume", "DIR"], "--resume: continues a run with the configuration saved in its "
                                            "checkpoint; give no CONFIG (and no --set but grid.max_memory_gb)"),
    (["run", "--resume", "DIR"], "DIR/checkpoint.npz: no such checkpoint (a run writes one with --checkpoint-every N)"),
    (["run", "--checkpoint-every", "0"], "--checkpoint-every: must be a positive number of scans, got 0"),
])
def test_resume_errors(tmp_path, capsys, argv, message):
    argv = [a.replace("DIR", str(tmp_path / "nothing")) for a in argv]
    assert main(argv) == 1
    assert message.replace("DIR", str(tmp_path / "nothing")) in capsys.readouterr().err


def test_a_file_that_is_not_a_checkpoint(tmp_path, capsys):
    (tmp_path / CHECKPOINT_FILE).write_bytes(b"not a zip")
    assert main(["run", "--resume", str(tmp_path)]) == 1
    assert f"{tmp_path / CHECKPOINT_FILE}: not a readable checkpoint" in capsys.readouterr().err



def test_a_checkpoint_keeps_the_wall_time_so_far_and_a_resume_does_not_time_the_fast_forward_again(
        tmp_path, monkeypatch):
    config = config_of([])
    pipeline = build_pipeline(config, output_dir=tmp_path / "cut").pipeline
    at_checkpoint = {}

    def step_done(step):
        if pipeline.summary.scans_processed == 4:
            write_checkpoint(tmp_path / CHECKPOINT_FILE, pipeline, config, None)
            at_checkpoint.update(wall=pipeline.summary.wall_time_s, source=pipeline.summary.timings_s["source"])
            raise Interrupted

    with pytest.raises(Interrupted):
        pipeline.run(after_step=step_done)
    checkpoint = read_checkpoint(tmp_path / CHECKPOINT_FILE)
    assert checkpoint.summary.wall_time_s == at_checkpoint["wall"] > 0.0
    resumed = build_pipeline(checkpoint.config, output_dir=tmp_path / "resumed").pipeline
    restore(resumed, checkpoint)
    # a clock that advances a second at every reading: each timed stage takes one second
    ticks = iter(range(10**6))
    monkeypatch.setattr(radarmap.pipeline.time, "perf_counter", lambda: float(next(ticks)))
    summary = resumed.run(resume=checkpoint.summary, skip_scans=checkpoint.scans_yielded)
    assert summary.wall_time_s > at_checkpoint["wall"]
    # the four scans read again are not timed again: three new scans and the end of the log are
    assert summary.timings_s["source"] == pytest.approx(at_checkpoint["source"] + 4.0, abs=1e-9)


def test_the_score_warm_up_is_in_the_effective_config_and_a_resume_must_keep_it(tmp_path):
    config = config_of(["output.predictive_warm_up_scans=2"])
    assembly = build_pipeline(config, output_dir=tmp_path / "a")
    assert assembly.effective_config["output"]["predictive_warm_up_scans"] == 2
    write_checkpoint(tmp_path / CHECKPOINT_FILE, assembly.pipeline, config, None)
    checkpoint = read_checkpoint(tmp_path / CHECKPOINT_FILE)
    other = build_pipeline(config_of(["output.predictive_warm_up_scans=3"]), output_dir=tmp_path / "b").pipeline
    with pytest.raises(radarmap.ConfigError, match="output.predictive_warm_up_scans"):
        restore(other, checkpoint)


class _Counts:
    """A third-party component's plain state: numpy scalars inside a list, a tuple."""

    def __init__(self):
        self.per_scan = [np.int64(12), np.float32(0.25), np.False_]
        self.window = (3, 4)
        self.ragged = None


def test_numpy_scalars_in_a_list_come_back_as_numbers_and_object_arrays_are_refused(tmp_path):
    from radarmap.checkpoint import component_state, restore_component

    config = config_of([])
    pipeline = build_pipeline(config, output_dir=tmp_path / "a").pipeline
    counts = _Counts()
    pipeline.noise_model = counts
    write_checkpoint(tmp_path / CHECKPOINT_FILE, pipeline, config, None)
    state = read_checkpoint(tmp_path / CHECKPOINT_FILE).states["noise_model"]
    back = _Counts.__new__(_Counts)
    back.window = ()
    restore_component(back, state)
    assert back.per_scan == [12, 0.25, False] and back.per_scan[2] is False and back.window == (3, 4)
    assert set(component_state(counts)) == {"per_scan", "window", "ragged"}
    counts.ragged = np.array([np.zeros(2), np.zeros(3)], dtype=object)
    with pytest.raises(radarmap.PluginError, match="noise_model: state 'ragged' is an array of Python objects"):
        write_checkpoint(tmp_path / "other.npz", pipeline, config, None)


def test_a_set_path_is_resumed_relative_to_the_folder_the_run_started_in(tmp_path, monkeypatch):
    """``--set source.path=REL`` is relative to the working directory; the resume, from another
    folder, finds the same log (it looked in the config file's folder)."""
    work = tmp_path / "work"
    assert main(["simulate", "--out", str(work / "carpark"), "--set", "n_scans=4", "--set", "n_azimuths=40",
                 "--set", "n_bins=200"]) == 0
    config_dir = tmp_path / "configs"
    config_dir.mkdir()
    (config_dir / "run.yaml").write_text((work / "carpark" / "log.yaml").read_text())
    monkeypatch.chdir(work)
    out = tmp_path / "out"

    class Stop:
        def run_started(self, info):
            pass

        def scan_done(self, step):
            if step.scan.index == 1:
                raise KeyboardInterrupt                   # as Ctrl-C

        def run_finished(self, summary):
            pass

    with pytest.raises(KeyboardInterrupt):
        radarmap.run(str(config_dir / "run.yaml"), overrides=["source.path=carpark", "source.truth=carpark/truth.npz"],
                     out=out, checkpoint_every=1, observers=[Stop()])
    monkeypatch.chdir(tmp_path)
    checkpoint = read_checkpoint(out / CHECKPOINT_FILE)
    resumed = build_pipeline(checkpoint.config, output_dir=tmp_path / "resumed")
    assert resumed.effective_config["source"]["path"] == str(work / "carpark")
    assert resumed.effective_config["source"]["truth"] == str(work / "carpark" / "truth.npz")


class StopAt(Observer):
    """An observer that interrupts the run, as Ctrl-C, once scan ``at`` is mapped."""

    def __init__(self, at):
        self.at = at
        self.scans_before = None

    def run_started(self, info):
        self.scans_before = info.scans_before

    def scan_done(self, step):
        if step.scan.index == self.at:
            raise KeyboardInterrupt


def test_a_set_path_survives_two_resumes_from_other_folders(tmp_path, monkeypatch):
    """A resume that checkpointed again took its own working folder for the --set paths read
    back: the second resume looked for the log beside the first resume."""
    work, elsewhere = tmp_path / "work", tmp_path / "elsewhere"
    elsewhere.mkdir()
    assert main(["simulate", "--out", str(work / "carpark"), "--set", "n_scans=6", "--set", "n_azimuths=40",
                 "--set", "n_bins=200"]) == 0
    out = tmp_path / "out"
    monkeypatch.chdir(work)
    with pytest.raises(KeyboardInterrupt):
        radarmap.run(str(work / "carpark" / "log.yaml"), overrides=["source.path=carpark", "output.exporters=[npz]"],
                     out=out, checkpoint_every=1, observers=[StopAt(1)])
    monkeypatch.chdir(elsewhere)
    resumed = StopAt(3)
    with pytest.raises(KeyboardInterrupt):
        radarmap.run(resume=out, checkpoint_every=1, observers=[resumed])
    assert resumed.scans_before == 1             # the observers are told where the run picks up
    monkeypatch.chdir(tmp_path)
    checkpoint = read_checkpoint(out / CHECKPOINT_FILE)
    assert checkpoint.scans_yielded == 3                 # the checkpoint after the scan before the stop
    assert build_pipeline(checkpoint.config).effective_config["source"]["path"] == str(work / "carpark")
    assert main(["run", "--resume", str(out), "--quiet"]) == 0


def test_a_damaged_checkpoint_is_a_data_error(tmp_path, capsys):
    """A file cut short or with a flipped byte was an internal error (BadZipFile), as were
    metadata without a key and a map state of other layers."""
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        radarmap.run(config_of([]), out=out, checkpoint_every=1, observers=[StopAt(2)])
    good = (out / CHECKPOINT_FILE).read_bytes()
    flipped = bytearray(good)
    flipped[len(good) // 3] ^= 0xFF
    for name, data in [("half", good[: len(good) // 2]), ("short", good[:-100]), ("flipped", bytes(flipped))]:
        (out / CHECKPOINT_FILE).write_bytes(data)
        assert main(["run", "--resume", str(out)]) == 1, name
        assert f"{out / CHECKPOINT_FILE}: not a readable checkpoint (BadZipFile" in capsys.readouterr().err, name
    with np.load(_as_file(tmp_path / "good.npz", good)) as saved:
        arrays = {k: saved[k] for k in saved.files}
    meta = json.loads(str(arrays["__meta__"]))
    for change, message in [(lambda m: m.pop("summary"), "its metadata is not a checkpoint's (KeyError: 'summary')"),
                            (lambda m: m.update(states=None), "its metadata is not a checkpoint's (AttributeError")]:
        broken = json.loads(json.dumps(meta))
        change(broken)
        np.savez(out / CHECKPOINT_FILE, **{**arrays, "__meta__": np.array(json.dumps(broken))})
        assert main(["run", "--resume", str(out)]) == 1
        assert f"{out / CHECKPOINT_FILE}: {message}" in capsys.readouterr().err
    np.savez(out / CHECKPOINT_FILE, **{k: v for k, v in arrays.items() if not k.startswith("grid/")})
    assert main(["run", "--resume", str(out)]) == 1
    assert f"{out / CHECKPOINT_FILE}: its map state lacks 'blocks'" in capsys.readouterr().err


def _as_file(path, data):
    path.write_bytes(data)
    return path


def test_a_bad_scan_mended_before_the_resume_is_refused(tmp_path, capsys):
    """With on_bad_scan: skip the fast-forward counts good scans: once a skipped file read again,
    the count landed a scan early, and that scan was mapped twice without a word."""
    log = tmp_path / "log"
    assert main(["simulate", "--out", str(log), "--set", "n_scans=6", "--set", "n_azimuths=40",
                 "--set", "n_bins=200"]) == 0
    pngs = sorted((log / "radar").glob("*.png"))
    good = pngs[2].read_bytes()
    pngs[2].write_bytes(b"not a png")
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        radarmap.run(str(log / "log.yaml"), overrides=["source.on_bad_scan=skip", "output.exporters=[npz]"], out=out,
                     checkpoint_every=1, observers=[StopAt(4)])
    checkpoint = read_checkpoint(out / CHECKPOINT_FILE)
    last = pngs.index(Path(checkpoint.last_scan["label"]))
    assert last > 2 and checkpoint.scans_yielded == last              # one file before it skipped
    pngs[2].write_bytes(good)
    assert main(["run", "--resume", str(out)]) == 1
    assert (f"its scan {last} is {pngs[last - 1]}, but the checkpoint was taken after {pngs[last]}; the log "
            "changed since" in capsys.readouterr().err)
    pngs[2].write_bytes(b"not a png")                  # as it was: the run goes on
    assert main(["run", "--resume", str(out), "--quiet"]) == 0
