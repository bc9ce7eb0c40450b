"""The ``rerun`` observer: what a run's recording holds, read back with Rerun's own reader, and
the errors of a bad parameter or a missing ``rerun-sdk``."""

from __future__ import annotations

import json
import math
import re
import socket
import sys
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import radarmap
from radarmap.cli import VIEW_SPAWN, main, view_observer, with_view
from radarmap.config import RawConfig
from radarmap_plugins.observers.rerun import (
    UNOBSERVED,
    block_max,
    detection_points_m,
    occupancy_percent,
    rerun_missing,
    variance_level,
    viewer_url,
)

needs_rerun = pytest.mark.skipif(rerun_missing(), reason="rerun-sdk is not installed (pip install 'radarmap[view]')")
#: A small simulated drive: scans of 120 azimuths and 300 bins.
SMALL = ["source.n_azimuths=120", "source.n_bins=300", "source.resolution_m=0.35", "output.exporters=[npz]"]
PER_SCAN = ("/world/detections", "/world/trajectory", "/world/vehicle")
MAPS = ("/world/map/mean", "/world/map/variance")


def read_recording(path: Path) -> dict[str, list[dict]]:
    """Every timed row of the recording's first store, by entity path, in scan order."""
    from rerun.chunk import RrdReader

    rows: dict[str, list[dict]] = defaultdict(list)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if "scan" not in batch.schema.names:
            continue
        columns = {name: batch.column(name) for name in batch.schema.names if name != "rerun.controls.RowId"}
        for i in range(batch.num_rows):
            rows[chunk.entity_path].append({name: (column[i].value if name.endswith("time") else column[i].as_py())
                                            for name, column in columns.items()})
    return {entity: sorted(entity_rows, key=lambda row: row["scan"]) for entity, entity_rows in rows.items()}


def run_with_view(tmp_path: Path, n_scans: int, **view) -> tuple[radarmap.RunReport, dict[str, list[dict]]]:
    observer = ", ".join(f"{key}: {json.dumps(value)}" for key, value in {"type": "rerun", **view}.items())
    report = radarmap.run("default", overrides=[*SMALL, f"source.n_scans={n_scans}", f"observers=[{{{observer}}}]"],
                          out=tmp_path)
    return report, read_recording(tmp_path / view.get("save", "run.rrd"))


def expected_map_scans(n_scans: int, every_scans: int) -> list[int]:
    """After the first scan, every ``every_scans`` after it, and after the last."""
    due = list(range(0, n_scans, every_scans))
    return due if due[-1] == n_scans - 1 else [*due, n_scans - 1]


@needs_rerun
@pytest.mark.parametrize(("n_scans", "every_scans"), [(6, 4), (5, 2)])
def test_a_runs_recording_holds_every_scan_and_the_map_when_due(tmp_path, n_scans, every_scans):
    report, rows = run_with_view(tmp_path, n_scans, save="view/run.rrd", every_scans=every_scans, max_map_share=1.0)
    for entity in PER_SCAN:
        assert [row["scan"] for row in rows[entity]] == list(range(n_scans)), entity
    times_ns = [row["radar_time"] for row in rows["/world/detections"]]
    assert len(set(times_ns)) == n_scans and times_ns == sorted(times_ns)
    assert sum(len(row["Points3D:positions"]) for row in rows["/world/detections"]) == report.record["detections"]
    for entity in MAPS:
        scans = [row["scan"] for row in rows[entity]]
        assert scans == expected_map_scans(n_scans, every_scans), entity
        assert len(scans) == math.ceil(n_scans / every_scans) + ((n_scans - 1) % every_scans != 0)
    # the last map is the run's map, placed on the map's grid, largest y on top
    final, spec = rows["/world/map/mean"][-1], report.occupancy_map.spec
    assert final["GridMap:format"][0]["width"] == spec.shape[1] and final["GridMap:format"][0]["height"] == spec.shape[0]
    assert final["GridMap:cell_size"] == [pytest.approx(spec.resolution_m)]
    assert final["GridMap:translation"][0][:2] == pytest.approx(list(spec.origin_m))
    assert bytes(final["GridMap:data"][0]) == occupancy_percent(report.occupancy_map).tobytes()
    assert report.record["config"]["observers"][0]["save"] == "view/run.rrd"


@needs_rerun
def test_maps_past_their_share_of_the_run_are_skipped_but_the_last_is_logged(tmp_path):
    _, rows = run_with_view(tmp_path, 5, every_scans=1, max_map_share=1e-9)
    assert [row["scan"] for row in rows["/world/map/mean"]] == [0, 4]
    assert [row["scan"] for row in rows["/world/detections"]] == [0, 1, 2, 3, 4]


@needs_rerun
def test_the_recording_carries_its_layout_and_a_z_up_world(tmp_path):
    from rerun.chunk import RrdReader

    run_with_view(tmp_path, 2)
    reader = RrdReader(tmp_path / "run.rrd")
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    static = {chunk.entity_path: chunk.to_record_batch().schema.names for chunk in reader.stream() if chunk.is_static}
    assert "ViewCoordinates:xyz" in static["/world"]


def test_images_put_the_largest_y_on_top_and_mark_unobserved_cells():
    spec = radarmap.GridSpec(resolution_m=1.0, size_m=(3.0, 2.0), origin_m=(0.0, 0.0))
    mean = np.array([[0.0, 0.25, 0.5], [0.9, 1.0, 0.5]])          # row 0 at the lowest y
    variance = np.array([[0.0, 0.125, 0.3], [0.25, 0.0, 0.1]])
    observations = np.array([[1, 1, 0], [1, 1, 1]])
    occupancy = radarmap.OccupancyMap(spec, mean, variance, observations, "test")
    assert occupancy_percent(occupancy).tolist() == [[90, 100, 50], [0, 25, UNOBSERVED]]
    assert variance_level(occupancy).tolist() == [[255, 0, 102], [0, 128, 255]]
    # two cells per pixel: a pixel shows its most occupied observed cell, its largest variance
    assert occupancy_percent(occupancy, 2).tolist() == [[100, 50]]
    assert variance_level(occupancy, 2).tolist() == [[255, 255]]


def test_block_max_pads_the_edges_with_the_fill():
    layer = np.arange(9.0).reshape(3, 3)
    assert block_max(layer, 1, -1.0) is layer
    assert block_max(layer, 2, -1.0).tolist() == [[4.0, 5.0], [7.0, 8.0]]


def test_detection_points_are_the_detected_bins_in_the_map_frame():
    scan = radarmap.Scan(power=np.ones((4, 3)), azimuths_rad=np.array([0.0, 0.5, 1.0, 1.5]) * np.pi,
                         resolution_m=2.0, timestamp_us=0, pose=radarmap.Pose2D(10.0, 5.0, np.pi / 2))
    mask = np.zeros((4, 3), dtype=bool)
    mask[0, 2] = mask[1, 0] = True          # 5 m ahead of the sensor (+y); 1 m to its left (-x)
    points = detection_points_m(scan, mask)
    assert points.dtype == np.float32 and points.shape == (2, 3)
    np.testing.assert_allclose(points, [[10.0, 10.0, 0.0], [9.0, 5.0, 0.0]], atol=1e-6)
    assert detection_points_m(scan, np.zeros((4, 3), dtype=bool)).shape == (0, 3)
    # of more than max_points, every k-th in scan order: here the first, third and fifth of five
    mask[:] = False
    mask[0, :] = mask[1, :2] = True
    thinned = detection_points_m(scan, mask, max_points=3)
    np.testing.assert_allclose(thinned, detection_points_m(scan, mask)[::2], atol=1e-6)


@needs_rerun
@pytest.mark.parametrize(("parameters", "message"), [
    ("every_scans: 0", r"observers\[0\]\.every_scans: must be in \[1, inf\], got 0"),
    ("max_map_share: 0", r"observers\[0\]\.max_map_share: must be in \(0, 1\], got 0"),
    ("save: run.txt", r"observers\[0\]\.save: expected a file name ending in \.rrd, got 'run\.txt'"),
    ("connect: viewer", r"observers\[0\]\.connect: expected a viewer's HOST:PORT \(e\.g\. 127\.0\.0\.1:9876\)"),
    ("spawn: true, connect: 'localhost:9876'", r"observers\[0\]\.spawn: and connect both stream to a viewer"),
    ("save: null", r"observers\[0\]\.save: is null and there is no connect or spawn"),
    ("max_points: 0", r"observers\[0\]\.max_points: must be in \[1, inf\], got 0"),
    ("every_scan: 5", r"observers\[0\]\.every_scan: unknown parameter \(did you mean 'every_scans'\?\)"),
])
def test_a_bad_parameter_is_a_config_error_naming_it(parameters, message):
    with pytest.raises(radarmap.ConfigError, match=message):
        radarmap.check("default", overrides=[f"observers=[{{type: rerun, {parameters}}}]"])


@needs_rerun
def test_spawning_without_a_display_is_refused_before_the_run(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(radarmap.ConfigError, match=r"observers\[0\]: spawn: there is no display to start a "
                                                   r"viewer on .* rerun FILE\.rrd"):
        radarmap.check("default", overrides=["observers=[{type: rerun, spawn: true}]"])


def test_without_rerun_the_config_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)             # `import rerun` now fails
    assert rerun_missing()
    host = radarmap.PluginHost(load_entrypoints=False)
    with pytest.raises(radarmap.MissingExtra) as error:
        radarmap.check("default", overrides=["observers=[{type: rerun, save: run.rrd}]"], host=host)
    assert str(error.value) == ("observers[0].type: rerun needs the optional package rerun-sdk: "
                                "pip install 'radarmap[view]'")
    from radarmap_plugins.observers.rerun import RerunView

    context = radarmap.BuildContext(grid=radarmap.GridSpec(resolution_m=1.0), rng=np.random.default_rng(0))
    with pytest.raises(radarmap.MissingExtra, match=r"pip install 'radarmap\[view\]'"):
        RerunView(RerunView.Params(), context=context)


def test_the_view_option_names_the_rerun_observer():
    assert view_observer(VIEW_SPAWN) == {"type": "rerun", "spawn": True, "save": None}
    assert view_observer("drive.rrd") == {"type": "rerun", "save": "drive.rrd"}
    assert view_observer("192.168.1.5:9876") == {"type": "rerun", "connect": "192.168.1.5:9876", "save": None}
    with pytest.raises(radarmap.ConfigError, match=r"--view: expected nothing .* got 'configs/town\.yaml' "
                                                   r"\(a config goes before --view"):
        view_observer("configs/town.yaml")
    config = RawConfig({"observers": ["rerun", {"type": "other"}, {"type": "rerun", "spawn": True}]}, None, "x")
    assert with_view(config, {"type": "rerun", "save": "a.rrd"}).data["observers"] == [
        {"type": "other"}, {"type": "rerun", "save": "a.rrd"}]
    assert config.data["observers"][0] == "rerun"                # the config read is left as it was


def test_viewer_urls():
    assert viewer_url("127.0.0.1:9876") == "rerun+http://127.0.0.1:9876/proxy"
    assert viewer_url("[::1]:9000") == "rerun+http://[::1]:9000/proxy"
    assert viewer_url("rerun+http://host:1/proxy") == "rerun+http://host:1/proxy"
    with pytest.raises(radarmap.ParameterError, match="connect"):
        viewer_url("host:99999")
    # URLs the viewer refuses were taken, and the recording lost once the writer started
    assert viewer_url("rerun+http://127.0.0.1:9876") == "rerun+http://127.0.0.1:9876/proxy"
    assert viewer_url("rerun+https://host:443/proxy/") == "rerun+https://host:443/proxy"
    # as rerun takes them: its default port, a viewer behind an HTTPS proxy, a relay
    assert viewer_url("rerun+http://127.0.0.1/proxy") == "rerun+http://127.0.0.1/proxy"
    assert viewer_url("rerun+https://viewer.example.org/proxy") == "rerun+https://viewer.example.org/proxy"
    assert viewer_url("rerun+http://127.0.0.1:9876/relay") == "rerun+http://127.0.0.1:9876/relay"
    for bad in ("rerun+http://", "rerun+http://host:99999/proxy", "rerun+http://host:9876/other",
                "rerun+http://:9876/proxy", "rerun+http://host:9876/proxy?x=1"):
        with pytest.raises(radarmap.ParameterError, match="expected a viewer's URL rerun\\+http://HOST:PORT/proxy"):
            viewer_url(bad)


@needs_rerun
@pytest.mark.parametrize("exporter", ["{type: npz, filename: run.rrd}", "{type: tiles, folder: run.rrd}"])
def test_a_recording_and_an_exporter_of_one_name_are_refused_before_the_run(exporter):
    """The npz was moved over the recording without a word; a tiles folder of its name failed
    once the whole log was mapped."""
    with pytest.raises(radarmap.ConfigError, match=re.escape(
            "observers: 'rerun' writes run.rrd, which exporter " f"'{exporter.split(',')[0][7:]}' writes too")):
        radarmap.check("default", overrides=[f"output.exporters=[{exporter}]", "observers=[{type: rerun, save: run.rrd}]"])
    radarmap.check("default", overrides=[f"output.exporters=[{exporter}]", "observers=[{type: rerun, save: view.rrd}]"])


@needs_rerun
def test_a_run_failing_in_its_exports_leaves_the_earlier_recording(tmp_path):
    """The recording was named when the scans ended, before the exports: a run that failed in
    them wrote nothing else, but replaced the earlier run's run.rrd."""
    small = ["source.n_azimuths=60", "source.n_bins=200", "observers=[{type: rerun}]"]
    radarmap.run("default", overrides=[*small, "source.n_scans=2", "output.exporters=[npz]"], out=tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    assert "run.rrd" in before
    (tmp_path / "map_tiles").mkdir()
    (tmp_path / "map_tiles" / "notes.txt").write_text("not a run's output")      # the tiles exporter refuses it
    with pytest.raises(radarmap.DataError, match="map_tiles: is a folder that is not empty"):
        radarmap.run("default", overrides=[*small, "source.n_scans=3", "output.exporters=[npz, tiles]"], out=tmp_path)
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    assert {name: after[name] for name in before} == before
    assert set(after) - set(before) == {"run.partial.rrd"}             # what the failed run recorded


@needs_rerun
def test_radarmap_run_view_saves_the_recording_in_the_output_folder(tmp_path, capsys):
    """--view wins over observers given with --set, wherever they are on the command line
    (before, --set observers=[] after it dropped the recording without a word)."""
    argv = ["run", "--quiet", "--out", str(tmp_path), "--view", "drive.rrd",
            *(item for override in [*SMALL, "source.n_scans=3", "observers=[]"] for item in ("--set", override))]
    assert main(argv) == 0, capsys.readouterr().err
    record = json.loads((tmp_path / "run.json").read_text())
    assert record["config"]["observers"][0]["save"] == "drive.rrd"
    assert [row["scan"] for row in read_recording(tmp_path / "drive.rrd")["/world/detections"]] == [0, 1, 2]


@needs_rerun
@pytest.mark.slow
def test_a_viewer_that_cannot_be_reached_is_a_warning_and_the_run_completes(tmp_path):
    with socket.socket() as probe:                      # a loopback port nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = radarmap.run("default", overrides=[*SMALL, "source.n_scans=2",
                                                    f"observers=[{{type: rerun, connect: '127.0.0.1:{port}'}}]"],
                              out=tmp_path)
    assert report.record["scans"]["processed"] == 2 and (tmp_path / "run.json").exists()
    assert (tmp_path / "run.rrd").exists()
    assert any("rerun view:" in str(w.message) for w in caught)


def test_messages_to_the_recording_process_read_back_whole_and_bad_ones_are_refused():
    import io
    import struct

    from radarmap_plugins.observers.rerun_writer import MAX_HEADER_BYTES, encode, read_message

    points = np.arange(12, dtype=np.float32).reshape(4, 3)
    image = np.arange(6, dtype=np.uint8).reshape(3, 2)[::-1]          # not contiguous: sent as its values
    stream = io.BytesIO(b"".join(bytes(part) for part in [*encode("scan", (points, image), index=3, xy=[1.5, 2.0]),
                                                            *encode("finish")]))
    header, arrays = read_message(stream)
    assert header == {"kind": "scan", "index": 3, "xy": [1.5, 2.0]}
    assert arrays[0].dtype == np.float32 and np.array_equal(arrays[0], points) and np.array_equal(arrays[1], image)
    assert read_message(stream) == ({"kind": "finish"}, [])
    assert read_message(stream) is None                                  # the end of the input
    whole = b"".join(bytes(part) for part in encode("scan", (points,)))
    with pytest.raises(ValueError, match=r"sent 40 of a message's 48 bytes"):
        read_message(io.BytesIO(whole[:-8]))
    with pytest.raises(ValueError, match=r"a message header of \d+ bytes"):
        read_message(io.BytesIO(struct.pack("<Q", MAX_HEADER_BYTES + 1)))
    with pytest.raises(ValueError, match="stopped within a message"):              # the header cut short
        read_message(io.BytesIO(whole[:8]))
    for spec, message in [({"dtype": "object", "shape": [1]}, "dtype 'object'"),
                          ({"dtype": "uint8", "shape": [1 << 20, 1 << 20]}, r"arrays of \d+ bytes in one message"),
                          ({"dtype": "uint8", "shape": [-1, 4]}, "dimension of -1"),
                          ({"dtype": "uint8", "shape": [1.9]}, "dimension of 1.9"),
                          ({"dtype": "uint8", "shape": [True]}, "dimension of True"),
                          ({"dtype": "uint8"}, "malformed message header")]:
        header = json.dumps({"kind": "scan", "arrays": [spec]}).encode()
        with pytest.raises(ValueError, match=message):
            read_message(io.BytesIO(struct.pack("<Q", len(header)) + header))
    for header in [b"[1, 2]", b'{"kind": "scan", "arrays": null}', b'{"kind": "scan"}', b"{not json",
                   b'{"kind": "scan", "arrays": [{"dtype": "uint8", "shape": [Infinity]}]}']:
        with pytest.raises(ValueError, match="malformed message header"):
            read_message(io.BytesIO(struct.pack("<Q", len(header)) + header))
    # no detections: an empty array goes through
    empty = b"".join(bytes(part) for part in encode("scan", (np.zeros((0, 3), dtype=np.float32),)))
    assert read_message(io.BytesIO(empty))[1][0].shape == (0, 3)


@needs_rerun
def test_a_recording_process_that_fails_is_a_warning_and_the_run_completes(tmp_path, monkeypatch):
    from radarmap_plugins.observers import rerun as view

    failing = tmp_path / "failing_writer.py"
    failing.write_text("import sys\nsys.stdin.buffer.read(8)\nsys.exit('the disk is full')\n")
    monkeypatch.setattr(view, "WRITER", failing)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = radarmap.run("default", overrides=[*SMALL, "source.n_scans=3", "observers=[{type: rerun}]"],
                              out=tmp_path / "out")
    assert report.record["scans"]["processed"] == 3 and (tmp_path / "out" / "run.json").exists()
    said = [str(w.message) for w in caught if "rerun view:" in str(w.message)]
    assert said == ["rerun view: the recording process failed (exit status 1): the disk is full"]


@needs_rerun
@pytest.mark.parametrize(("sleeper", "said"), [
    ("import time\ntime.sleep(60)\n", "the recording process took nothing for 2 s and was stopped"),
    ("import sys, time\nsys.stdin.buffer.read()\ntime.sleep(60)\n", "the recording process did not finish within 2 s"),
])
def test_a_recording_process_that_hangs_is_stopped_and_the_run_completes(tmp_path, monkeypatch, sleeper, said):
    from radarmap_plugins.observers import rerun as view

    hanging = tmp_path / "hanging_writer.py"
    hanging.write_text(sleeper)
    monkeypatch.setattr(view, "WRITER", hanging)
    monkeypatch.setattr(view, "QUEUED_MESSAGES", 1)
    monkeypatch.setattr(view, "EXIT_TIMEOUT_S", 2.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = radarmap.run("default", overrides=[*SMALL, "source.n_scans=4", "observers=[{type: rerun, every_scans: 1, "
                                                    "max_map_share: 1.0}]"], out=tmp_path / "out")
    assert report.record["scans"]["processed"] == 4
    messages = [str(w.message) for w in caught if "rerun view:" in str(w.message)]
    assert len(messages) == 1 and messages[0].startswith(f"rerun view: {said}"), messages



@needs_rerun
def test_scans_without_detections_are_recorded(tmp_path):
    report = radarmap.run("default", overrides=[*SMALL, "source.n_scans=2", "detector.noise_power=1e30",
                                                "observers=[{type: rerun}]"], out=tmp_path)
    assert report.record["detections"] == 0
    rows = read_recording(tmp_path / "run.rrd")
    assert [len(row["Points3D:positions"]) for row in rows["/world/detections"]] == [0, 0]


class FailsToStart:
    name = "fails_to_start"

    def run_started(self, info):
        raise RuntimeError("no display")

    def scan_done(self, step):
        pass

    def run_finished(self, summary):
        pass


@needs_rerun
def test_a_later_observer_failing_to_start_still_ends_the_recording(tmp_path):
    with pytest.raises(radarmap.PluginError, match="fails_to_start"):
        radarmap.run("default", overrides=[*SMALL, "source.n_scans=2", "observers=[{type: rerun}]"], out=tmp_path,
                     observers=[FailsToStart()])
    from rerun.chunk import RrdReader

    # flushed and closed by its process; a run that failed keeps it beside, as run.partial.rrd
    assert len(RrdReader(tmp_path / "run.partial.rrd").recordings()) == 1
    assert not (tmp_path / "run.rrd").exists()


def test_a_failed_run_does_not_replace_an_earlier_runs_recording(tmp_path):
    radarmap.run("default", overrides=[*SMALL, "source.n_scans=2", "observers=[{type: rerun}]"], out=tmp_path)
    good = (tmp_path / "run.rrd").read_bytes()
    with pytest.raises(radarmap.PluginError, match="fails_to_start"):
        radarmap.run("default", overrides=[*SMALL, "source.n_scans=2", "observers=[{type: rerun}]"], out=tmp_path,
                     observers=[FailsToStart()])
    assert (tmp_path / "run.rrd").read_bytes() == good
    assert (tmp_path / "run.partial.rrd").is_file()
    assert not list(tmp_path.glob(".*recording"))
