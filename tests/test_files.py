"""Output folders written whole or not at all (radarmap.files)."""

from __future__ import annotations

import os

import pytest

import radarmap
from radarmap import DataError
from radarmap import files


def _stage(out, names, *, folder=None):
    with files.staging_directory(out) as stage:
        for name in names:
            (stage / name).write_text("new\n")
        if folder is not None:
            (stage / folder).mkdir()
            (stage / folder / "index.json").write_text("{}")


def test_a_failed_move_puts_every_file_back(tmp_path, monkeypatch):
    """The second of three moves fails (a shared folder's sticky bit, a busy file): the first
    file is the earlier run's again, and no new file is left."""
    for name in ("map.npz", "map.pgm", "run.json"):
        (tmp_path / name).write_text("old\n")
    (tmp_path / "map_tiles").mkdir()
    (tmp_path / "map_tiles" / "index.json").write_text("old")
    real, calls = os.replace, []

    def flaky(src, dst):
        calls.append(dst)
        if len(calls) == 4:                  # map.npz set aside and moved; map.pgm set aside; its move fails
            raise PermissionError(1, "Operation not permitted", str(dst))
        return real(src, dst)

    monkeypatch.setattr(files.os, "replace", flaky)
    with pytest.raises(PermissionError):
        _stage(tmp_path, ["map.npz", "map.pgm", "run.json"], folder="map_tiles")
    monkeypatch.setattr(files.os, "replace", real)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.npz", "map.pgm", "map_tiles", "run.json"]
    assert all((tmp_path / name).read_text() == "old\n" for name in ("map.npz", "map.pgm", "run.json"))
    assert (tmp_path / "map_tiles" / "index.json").read_text() == "old"


def test_a_folder_of_other_files_is_not_replaced_by_map_tiles(tmp_path):
    (tmp_path / "map_tiles").mkdir()
    (tmp_path / "map_tiles" / "my_notes.txt").write_text("mine")
    with pytest.raises(DataError, match="map_tiles: is a folder that is not empty and holds no index.json"):
        _stage(tmp_path, ["map.npz"], folder="map_tiles")
    assert (tmp_path / "map_tiles" / "my_notes.txt").read_text() == "mine"
    assert not (tmp_path / "map.npz").exists()


def test_a_run_leaves_a_users_folder_of_the_tiles_name_alone(tmp_path):
    out = tmp_path / "out"
    (out / "map_tiles").mkdir(parents=True)
    (out / "map_tiles" / "my_notes.txt").write_text("mine")
    with pytest.raises(DataError, match="not replacing it with map_tiles"):
        radarmap.run("default", overrides=["source.max_scans=2", "output.exporters=[tiles]"], out=out)
    assert (out / "map_tiles" / "my_notes.txt").read_text() == "mine"
    # an earlier run's tiles are replaced whole
    (out / "map_tiles" / "my_notes.txt").unlink()
    radarmap.run("default", overrides=["source.max_scans=2", "output.exporters=[tiles]"], out=out)
    radarmap.run("default", overrides=["source.max_scans=3", "output.exporters=[tiles]"], out=out)
    assert (out / "map_tiles" / "index.json").is_file()


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc to name a flushed descriptor")
def test_every_file_of_a_run_reaches_the_disk_before_its_name_does(tmp_path, monkeypatch):
    """A power cut must leave the old file or the new one, never an empty or partial file
    under the name: each output's data is flushed (fsync) before it is renamed into place, and
    the folder's entries after the last rename. Before, nothing was flushed."""
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.path.realpath(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(src, dst):
        events.append(("replace", os.path.realpath(src), os.path.realpath(dst)))
        return real_replace(src, dst)

    monkeypatch.setattr(files.os, "fsync", fsync)
    monkeypatch.setattr(files.os, "replace", replace)
    out = tmp_path / "out"
    radarmap.run("default", overrides=["source.max_scans=2"], out=out)
    written = sorted(p.name for p in out.iterdir())
    assert {"map.npz", "map.pgm", "map.yaml", "map_mean.png", "run.json", "trajectory.tum"} <= set(written)
    for name in written:
        final = os.path.realpath(out / name)
        into_place = [i for i, e in enumerate(events) if e[0] == "replace" and e[2] == final]
        assert into_place, name
        source = events[into_place[-1]][1]
        assert ("fsync", source) in events[:into_place[-1]], f"{name}: renamed before its data was flushed"
    last_move = max(i for i, e in enumerate(events) if e[0] == "replace" and os.path.dirname(e[2]) == str(out))
    assert ("fsync", os.path.realpath(out)) in events[last_move + 1:]


def test_an_output_folder_name_longer_than_file_systems_take_is_refused_before_any_work(tmp_path):
    """Before, check passed and the run ended in an internal error (OSError: file name too long)."""
    with pytest.raises(DataError, match=r"has a name of 300 bytes; file systems take at most 255"):
        files.check_writable_folder(tmp_path / ("a" * 300), "output.dir")
