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
