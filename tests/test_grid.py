"""The map's block store: growing maps equal fixed ones, resume identically, and keep to their memory."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

import radarmap
from radarmap import BlockStore, GridSpec, MemoryLimitError
from radarmap.checkpoint import CHECKPOINT_FILE, read_checkpoint, write_checkpoint
from radarmap.cli import EXIT_MEMORY_LIMIT, main
from radarmap.grid import PoolArray
from radarmap.mapio import read_map
from radarmap.pipeline import build_pipeline

GROWING = ["grid.size_m=null", "grid.origin_m=null"]
SMALL = ["source.n_scans=6", "source.n_azimuths=90", "source.n_bins=300", "grid.resolution_m=0.5",
         "detector.type=os", "likelihood.type=swerling1", "output.exporters=[npz]"]
FILTERS = {
    "binary_bayes": ["filter.type=binary_bayes"],
    "moment": ["filter.type=moment"],
    "evidential": ["filter.type=evidential"],
    "particle": ["filter.type=particle", "filter.n_particles=16"],
    "particle, full": ["filter.type=particle", "filter.n_particles=8", "filter.mixing=full",
                       "filter.n_likelihood_samples=3"],
}


def growing_store(block_cells=4, resolution_m=1.0):
    return BlockStore(GridSpec(resolution_m=resolution_m, block_cells=block_cells))


def test_blocks_are_allocated_on_first_touch_and_cells_never_move():
    store = growing_store()
    values = store.layers("test", value=(np.float64, -1.0))
    first = store.locate(np.array([0, 3, -1]), np.array([0, 0, -5]))
    assert store.n_blocks == 2                                   # (0, 0) and (-1, -2)
    values.value[first] = [1.0, 2.0, 3.0]
    rng = np.random.default_rng(1)
    for _ in range(20):                                         # grow well past the first blocks
        store.locate(rng.integers(-500, 500, 200), rng.integers(-500, 500, 200))
    assert store.n_blocks > 100
    np.testing.assert_array_equal(store.locate(np.array([0, 3, -1]), np.array([0, 0, -5])), first)
    np.testing.assert_array_equal(values.value[first], [1.0, 2.0, 3.0])
    assert np.count_nonzero(values.value == -1.0) == store.n_cells - 3      # new cells at the fill value


def test_locate_and_lattice_cells_are_inverse_and_every_cell_has_its_own_index():
    store = growing_store(block_cells=8)
    ix, iy = np.meshgrid(np.arange(-37, 29), np.arange(-11, 42))
    flat = store.locate(ix.ravel(), iy.ravel())
    assert np.unique(flat).size == flat.size
    back_x, back_y = store.lattice_cells(flat)
    np.testing.assert_array_equal(back_x, ix.ravel())
    np.testing.assert_array_equal(back_y, iy.ravel())


def test_dense_layout_matches_a_cell_by_cell_reference():
    store = growing_store(block_cells=4, resolution_m=0.5)
    rng = np.random.default_rng(2)
    ix, iy = rng.integers(-30, 17, 300), rng.integers(-9, 40, 300)
    flat = store.locate(ix, iy)
    values = np.zeros(store.n_cells)
    values[flat] = rng.random(flat.size)
    dense = store.dense(values, np.nan)
    spec = store.map_spec()
    x0, y0 = (int(round(o / spec.resolution_m)) for o in spec.origin_m)
    # every allocated cell at its lattice place, NaN where no block was allocated
    expected = np.full(spec.shape, np.nan)
    all_cells = np.arange(store.n_cells)
    cx, cy = store.lattice_cells(all_cells)
    for c, x, y in zip(all_cells, cx, cy):
        expected[y - y0, x - x0] = values[c]
    np.testing.assert_array_equal(dense, expected)
    assert spec.origin_m[0] <= ix.min() * 0.5 and spec.extent_m()[1] >= (ix.max() + 1) * 0.5


def test_a_bounded_store_is_one_block_indexed_row_major():
    spec = GridSpec(resolution_m=0.5, size_m=(3.0, 2.0), origin_m=(-1.0, 4.0))
    store = BlockStore(spec)
    assert store.n_blocks == 1 and store.n_cells == 24 and store.map_spec() == spec
    iy, ix = np.divmod(np.arange(24), 6)
    np.testing.assert_array_equal(store.locate(ix - 2, iy + 8), np.arange(24))


def test_pool_arrays_grow_in_place():
    array = PoolArray(np.float32, (3,), 0.25, reserve_bytes=2**30)
    array.resize(10)[:] = 1.0
    address = array.values.ctypes.data
    array.resize(100_000)
    assert array.values.ctypes.data == address                     # no copy, no move
    assert np.all(array.values[:10] == 1.0) and np.all(array.values[10:] == 0.25)


def run_pair(tmp_path, config_overrides, name):
    """A growing run, and a fixed-grid run over the growing map's extent."""
    growing = radarmap.run("default", overrides=[*config_overrides, *GROWING], out=tmp_path / f"{name}-growing")
    spec = growing.occupancy_map.spec
    bounds = [f"grid.size_m=[{spec.size_m[0]!r}, {spec.size_m[1]!r}]",
              f"grid.origin_m=[{spec.origin_m[0]!r}, {spec.origin_m[1]!r}]"]
    fixed = radarmap.run("default", overrides=[*config_overrides, *bounds], out=tmp_path / f"{name}-fixed")
    return growing, fixed


def assert_same_map(a, b):
    assert a.spec.shape == b.spec.shape
    np.testing.assert_allclose(a.spec.origin_m, b.spec.origin_m, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(a.observations, b.observations)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.variance, b.variance)
    for name in a.layers:
        np.testing.assert_array_equal(a.layers[name], b.layers[name])


@pytest.mark.parametrize("name", FILTERS)
def test_a_growing_map_equals_the_fixed_map_of_its_extent(tmp_path, name):
    growing, fixed = run_pair(tmp_path, [*SMALL, *FILTERS[name]], name.replace(", ", "-"))
    assert growing.record["bins_outside_grid"] == 0
    assert growing.record["map"]["storage"]["blocks"] > 1
    assert fixed.record["map"]["storage"]["blocks"] == 1
    assert growing.record["cell_updates"] == fixed.record["cell_updates"]
    assert_same_map(growing.occupancy_map, fixed.occupancy_map)


def test_a_growing_car_park_run_maps_every_bin(tmp_path):
    # the bounded default of before lost 45 % of the informative bins outside its 200 m square
    report = radarmap.run("default", overrides=["source.n_scans=3", *GROWING, "output.exporters=[]"],
                          out=tmp_path / "out")
    assert report.record["bins_outside_grid"] == 0 and report.record["bins_inside_grid"] > 0
    storage = report.record["map"]["storage"]
    assert storage["state_bytes"] >= storage["cells_allocated"] * 12      # log-odds and observations
    memory = report.record["memory"]
    assert memory["peak_resident_bytes"] >= memory["peak_resident_bytes_mapping"] > storage["state_bytes"]


@pytest.mark.parametrize("name", ["moment", "particle"])
def test_an_interrupted_growing_run_resumes_to_the_identical_map(tmp_path, name):
    config = radarmap.read_config("default", [*SMALL, *FILTERS[name], *GROWING])
    whole = radarmap.run(config, out=tmp_path / "whole")
    pipeline = build_pipeline(config, output_dir=tmp_path / "cut").pipeline
    for step in pipeline.steps():
        if pipeline.summary.scans_processed == 3:
            write_checkpoint(tmp_path / CHECKPOINT_FILE, pipeline, config, None)
            break
    checkpoint = read_checkpoint(tmp_path / CHECKPOINT_FILE)
    resumed = radarmap.run(resume=checkpoint, out=tmp_path / "resumed")
    assert_same_map(resumed.occupancy_map, whole.occupancy_map)


def _room_for_three_scans(overrides, tmp_path, monkeypatch) -> float:
    """A grid.max_memory_gb that the map of ``overrides`` passes during its fourth scan, with the
    process's resident memory made deterministic: 1 GiB and the maps' state."""
    pipeline = build_pipeline(radarmap.read_config("default", overrides), output_dir=tmp_path).pipeline
    state_bytes = [pipeline.store.state_bytes() for _ in pipeline.steps()]
    stores, init = [], BlockStore.__init__

    def register(self, spec):
        init(self, spec)
        stores.append(self)

    monkeypatch.setattr(BlockStore, "__init__", register)
    monkeypatch.setattr(radarmap.grid, "resident_bytes", lambda: 2**30 + sum(s.state_bytes() for s in stores))
    return (2**30 + (state_bytes[2] + state_bytes[3]) // 2) / 2**30


def test_a_run_that_cannot_be_resumed_stops_at_its_memory_limit_without_a_checkpoint(tmp_path, capsys, monkeypatch):
    """With kiss-icp's odometry the stop wrote a checkpoint and promised --resume goes on; the
    resume then refused it."""
    pytest.importorskip("kiss_icp")
    overrides = [*SMALL, *GROWING, "source.speed_mps=40", "odometry.type=kiss_icp", "odometry.z_min_db=20"]
    limit_gb = _room_for_three_scans(overrides, tmp_path, monkeypatch)
    out = tmp_path / "limited"
    status = main(["run", "default", "--quiet", "--out", str(out), *[a for o in overrides for a in ("--set", o)],
                   "--set", f"grid.max_memory_gb={limit_gb!r}"])
    assert status == 1
    assert re.search(r"grid\.max_memory_gb: .* Stopped after \d scans without a checkpoint \(odometry kiss_icp cannot "
                     r"resume a run: kiss-icp's map lives in its C\+\+ core, which is not saved\): run it again with a "
                     r"higher grid\.max_memory_gb$", capsys.readouterr().err.strip())
    assert not (out / CHECKPOINT_FILE).exists()


def test_a_memory_limit_stops_the_run_with_a_checkpoint_and_it_goes_on_with_a_higher_one(tmp_path, capsys,
                                                                                         monkeypatch):
    # a fast drive, so that the map keeps growing; a likelihood estimator that learns from the
    # map and a CFAR detector change state in a scan before the map grows
    overrides = [*SMALL, *FILTERS["particle"], *GROWING, "source.speed_mps=40", "likelihood.pfa_uncertainty=0.5",
                 "likelihood.adapt_pfa=true"]
    whole = radarmap.run("default", overrides=overrides, out=tmp_path / "whole")
    limit_gb = _room_for_three_scans(overrides, tmp_path, monkeypatch)
    out = tmp_path / "limited"
    status = main(["run", "default", "--quiet", "--out", str(out), *[a for o in overrides for a in ("--set", o)],
                   "--set", f"grid.max_memory_gb={limit_gb!r}"])
    assert status == EXIT_MEMORY_LIMIT
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "grid.max_memory_gb:" in err and "checkpoint" in err
    assert (out / CHECKPOINT_FILE).is_file() and not (out / "run.json").exists()
    checkpoint = read_checkpoint(out / CHECKPOINT_FILE)
    assert checkpoint.scans_yielded == checkpoint.summary.scans_processed == 3

    with pytest.raises(radarmap.ConfigError, match="grid.max_memory_gb"):
        radarmap.run(resume=out, overrides=["filter.n_particles=4"])
    resumed = radarmap.run(resume=out, overrides=["grid.max_memory_gb=20"])
    assert_same_map(resumed.occupancy_map, whole.occupancy_map)
    assert resumed.record["reports"] == whole.record["reports"]
    assert resumed.record["cell_updates"] == whole.record["cell_updates"]
    assert json.loads((out / "run.json").read_text())["scans"]["processed"] == 6


def test_memory_limit_error_is_raised_before_anything_is_allocated():
    store = BlockStore(GridSpec(resolution_m=1.0, block_cells=16, max_memory_gb=1e-6))
    store.layers("test", value=(np.float64, 0.0))
    with pytest.raises(MemoryLimitError, match="grid.max_memory_gb: 1 new blocks of the map"):
        store.locate(np.array([0]), np.array([0]))
    assert store.n_blocks == 0 and store.n_cells == 0


def test_a_bounded_grid_too_large_for_the_memory_limit_is_refused_as_its_layers_are_made():
    """A bounded grid is one block, allocated whole before any layer exists: its layers (and the
    map laid out for export) are checked against the limit as they are made. Before, neither
    was, and a run over a 5000 x 5000 grid limited to 0.45 GiB peaked at 1.2 GiB."""
    store = BlockStore(GridSpec(resolution_m=1.0, size_m=(100.0, 100.0), max_memory_gb=1e-6))
    with pytest.raises(MemoryLimitError, match=r"grid.max_memory_gb: test.value over 10000 cells \(0 MiB\)"):
        store.layers("test", value=(np.float64, 0.0))
    roomy = BlockStore(GridSpec(resolution_m=1.0, size_m=(100.0, 100.0)))
    values = roomy.layers("test", value=(np.float64, 0.5)).value
    roomy.limit_bytes = 1
    with pytest.raises(MemoryLimitError, match="the map laid out on its bounding box"):
        roomy.dense(values, 0.0)


def test_growing_grid_settings_are_checked(tmp_path):
    with pytest.raises(radarmap.ConfigError, match="grid.origin_m: places a bounded grid"):
        radarmap.check("default", overrides=["grid.size_m=null"])
    with pytest.raises(radarmap.ConfigError, match="grid.size_m: a bounded grid of 20000 x 20000 cells"):
        radarmap.check("default", overrides=["grid.size_m=[5000, 5000]", "grid.origin_m=[0, 0]"])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["binary_bayes", "moment", "evidential", "particle"])
def test_on_the_real_oxford_scans_a_growing_map_equals_the_fixed_one(oxford_path, tmp_path, name):
    overrides = [f"source.path={oxford_path}", "source.max_scans=3", "detector.type=os", "likelihood.type=swerling1",
                 "output.exporters=[]", *FILTERS[name]]
    config = "oxford"
    growing = radarmap.run(config, overrides=overrides, out=tmp_path / "growing")
    spec = growing.occupancy_map.spec
    fixed = radarmap.run(config, overrides=[*overrides, f"grid.size_m=[{spec.size_m[0]!r}, {spec.size_m[1]!r}]",
                                            f"grid.origin_m=[{spec.origin_m[0]!r}, {spec.origin_m[1]!r}]"],
                         out=tmp_path / "fixed")
    assert growing.record["bins_outside_grid"] == 0 and growing.record["map"]["storage"]["blocks"] > 1
    assert_same_map(growing.occupancy_map, fixed.occupancy_map)


def test_a_growing_run_writes_its_tiles_again_into_the_same_folder_and_they_read_back(tmp_path):
    overrides = ["source.n_scans=3", "source.n_azimuths=60", "source.n_bins=200", *GROWING,
                 "output.exporters=[npz, {type: tiles, tile_cells: 100}]"]
    for seed in (0, 1):                          # the second run replaces the first one's tiles
        report = radarmap.run("default", overrides=[*overrides, f"seed={seed}"], out=tmp_path)
    assert_same_map(read_map(tmp_path / "map_tiles"), report.occupancy_map)
    assert_same_map(read_map(tmp_path / "map.npz"), report.occupancy_map)


@pytest.mark.parametrize("spec", [GridSpec(resolution_m=0.5, block_cells=4),
                                  GridSpec(resolution_m=0.5, size_m=(7.0, 3.0), origin_m=(-2.0, 1.0))])
def test_layers_computed_a_few_blocks_at_a_time_are_laid_out_as_whole_ones(spec):
    store = BlockStore(spec)
    rng = np.random.default_rng(3)
    if not spec.bounded:
        store.locate(rng.integers(-40, 40, 100), rng.integers(-20, 60, 100))
    values = rng.random(store.n_cells)
    counts = rng.integers(0, 5, store.n_cells).astype(np.int32)
    a, b = store.dense_of(lambda cells: (values[cells], counts[cells]), (np.nan, np.int32(-1)), chunk_cells=20)
    np.testing.assert_array_equal(a, store.dense(values, np.nan))
    np.testing.assert_array_equal(b, store.dense(counts, -1))
    assert b.dtype == np.int32


def test_blocks_far_apart_are_found_and_allocated_in_key_order():
    store = growing_store(block_cells=4)
    ix = np.array([0, 40_000_000, -3, 5, 40_000_001, -40_000_000])
    iy = np.array([0, -7, 12_000_000, 1, -7, 3])
    cells = store.locate(ix, iy)                 # spans too many blocks for a table of them
    back_x, back_y = store.lattice_cells(cells)
    np.testing.assert_array_equal(back_x, ix)
    np.testing.assert_array_equal(back_y, iy)
    assert cells[1] // 16 == cells[4] // 16      # one block
    # (0, 0), (1, 0), (1e7, -2), (-1, 3e6), (-1e7, 0), allocated by row, then column
    np.testing.assert_array_equal(store.block_coordinates,
                                  [[10_000_000, -2], [-10_000_000, 0], [0, 0], [1, 0], [-1, 3_000_000]])
    np.testing.assert_array_equal(store.locate(ix, iy), cells)


def test_pool_arrays_beyond_their_reservation_grow_by_doubling_and_keep_their_values():
    array = PoolArray(np.int32, (), -1, reserve_bytes=8)            # room for two values
    array.resize(2)[:] = [4, 5]
    array.resize(9)
    np.testing.assert_array_equal(array.values, [4, 5, -1, -1, -1, -1, -1, -1, -1])
    assert array.nbytes == 36
