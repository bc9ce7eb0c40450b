"""Exports of a large map (PNG overview, nav2, npz, map tiles) are written and read back equal."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

import radarmap
from radarmap import BuildContext, DataError, GridSpec, OccupancyMap
from radarmap.mapio import (
    TILES_INDEX,
    iter_map_tiles,
    read_map,
    read_map_npz,
    read_map_png,
    read_map_tiles,
    read_nav2_map,
    write_map_tiles,
)
from radarmap_plugins.exporters.png import layer_rgba, reduce_layer

N_Y, N_X, RESOLUTION_M, ORIGIN_M = 2200, 3000, 0.2, (-311.7, 1234.5)
TILE_CELLS = 256          # divides neither side


def synthetic_map(n_y: int, n_x: int, *, seed: int = 0, n_regions: int = 25) -> OccupancyMap:
    """Rectangles of observed cells at random (about an eighth of the map), the prior (mean 0.5,
    variance 0, log-odds 0) elsewhere, as a filter leaves never-observed cells. The means are
    multiples of 1/1024, which deflate faster than full-precision noise, to keep the tests fast."""
    rng = np.random.default_rng(seed)
    observations = np.zeros((n_y, n_x), dtype=np.int64)
    for _ in range(n_regions):                                    # a loop over regions, not cells
        h, w = rng.integers(1, n_y // 7 + 2), rng.integers(1, n_x // 7 + 2)
        y0, x0 = rng.integers(0, n_y - h + 1), rng.integers(0, n_x - w + 1)
        observations[y0:y0 + h, x0:x0 + w] += rng.integers(1, 30)
    observed = observations > 0
    mean = np.full((n_y, n_x), 0.5)
    mean[observed] = rng.integers(1, 1024, observed.sum()) / 1024
    variance = np.where(observed, mean * (1.0 - mean), 0.0)
    spec = GridSpec(resolution_m=RESOLUTION_M, size_m=(n_x * RESOLUTION_M, n_y * RESOLUTION_M), origin_m=ORIGIN_M)
    return OccupancyMap(spec, mean, variance, observations, "Bernoulli variance p(1-p)",
                        {"log_odds": np.log(mean / (1.0 - mean)).astype(np.float32)})


@pytest.fixture(scope="module")
def large_map() -> OccupancyMap:
    return synthetic_map(N_Y, N_X)


@pytest.fixture(scope="module")
def large_tiles(large_map, tmp_path_factory):
    """The large map exported by the tiles exporter: what it returned, and the folder."""
    directory = tmp_path_factory.mktemp("large_tiles")
    return export("tiles", large_map, directory, tile_cells=TILE_CELLS), directory / "map_tiles"


@pytest.fixture
def small_map() -> OccupancyMap:
    return synthetic_map(300, 410, seed=3, n_regions=12)


def exporter(name: str, occupancy_map: OccupancyMap, **params):
    context = BuildContext(grid=occupancy_map.spec, rng=np.random.default_rng(0))
    return radarmap.create("exporter", {"type": name, **params}, context=context)


def export(name: str, occupancy_map: OccupancyMap, directory, **params):
    return exporter(name, occupancy_map, **params).export(occupancy_map, directory)


def assert_equal(got: np.ndarray, want: np.ndarray) -> None:
    """``np.testing.assert_array_equal``, fast on large arrays that are equal."""
    if not (got.shape == want.shape and np.array_equal(got, want, equal_nan=got.dtype.kind == "f")):
        np.testing.assert_array_equal(got, want)


def assert_maps_equal(back: OccupancyMap, occupancy_map: OccupancyMap, *, same_dtypes: bool = True) -> None:
    assert back.spec == occupancy_map.spec
    assert back.variance_meaning == occupancy_map.variance_meaning
    assert set(back.layers) == set(occupancy_map.layers)
    pairs = [(back.mean, occupancy_map.mean), (back.variance, occupancy_map.variance),
             (back.observations, occupancy_map.observations),
             *((back.layers[name], layer) for name, layer in occupancy_map.layers.items())]
    for got, want in pairs:
        assert_equal(got, want)
        assert not same_dtypes or got.dtype == want.dtype


# --- PNG -------------------------------------------------------------------------------------

def reduce_reference(layer, observed, k, statistic):
    """Block by block, with Python loops: the reduced layer and which blocks hold an observed cell."""
    m_y, m_x = math.ceil(layer.shape[0] / k), math.ceil(layer.shape[1] / k)
    values, seen = np.full((m_y, m_x), np.nan), np.zeros((m_y, m_x), bool)
    for by in range(m_y):
        for bx in range(m_x):
            block = layer[by * k:(by + 1) * k, bx * k:(bx + 1) * k][observed[by * k:(by + 1) * k, bx * k:(bx + 1) * k]]
            if block.size:
                seen[by, bx] = True
                values[by, bx] = block.max() if statistic == "max" else block.mean()
    return values, seen


@pytest.mark.parametrize("k", [1, 3, 4, 7])
@pytest.mark.parametrize("statistic", ["max", "mean"])
def test_reduce_layer_matches_a_block_by_block_reference(k, statistic):
    rng = np.random.default_rng(k)
    layer, observed = rng.random((23, 38)), rng.random((23, 38)) < 0.3
    values, seen = reduce_layer(layer, observed, k, statistic=statistic)
    want_values, want_seen = reduce_reference(layer, observed, k, statistic)
    np.testing.assert_array_equal(seen, want_seen)
    np.testing.assert_allclose(values, want_values, rtol=1e-12, atol=0)     # NaN where unseen, both


def test_the_max_reduction_keeps_a_one_cell_wall_visible():
    layer = np.full((16, 16), 0.1)
    layer[:, 5] = 0.9
    observed = np.ones(layer.shape, bool)
    assert np.all(reduce_layer(layer, observed, 8, statistic="max")[0][:, 0] == 0.9)
    assert np.all(reduce_layer(layer, observed, 8, statistic="mean")[0][:, 0] == pytest.approx(0.2))


def test_png_of_a_map_larger_than_the_pixel_limit_is_an_overview_that_says_so(large_map, tmp_path):
    written = export("png", large_map, tmp_path, max_pixels=450)
    assert [p.name for p in written] == ["map_mean.png", "map_variance.png"]
    k = 7                                                    # ceil(3000 / 450), dividing neither side
    with Image.open(tmp_path / "map_mean.png") as image:     # the text chunk, read without radarmap
        assert "overview: 1 pixel = 7 x 7 cells (1.4 m)" in image.text["Description"]
        assert json.loads(image.text["radarmap"])["downsample_factor"] == k
    observed = large_map.observations > 0
    for path, layer, statistic, cmap, vmax in [
        (written[0], large_map.mean, "max", "gray_r", 1.0),
        (written[1], large_map.variance, "mean", "magma", float(large_map.variance.max())),
    ]:
        png = read_map_png(path)
        assert (png.downsample_factor, png.upsample_factor) == (k, 1)
        assert png.pixel_size_m == pytest.approx(k * RESOLUTION_M)
        assert png.origin_m == ORIGIN_M and png.map_shape == (N_Y, N_X) and png.resolution_m == RESOLUTION_M
        assert png.data.shape == (math.ceil(N_Y / k), math.ceil(N_X / k), 4)
        assert statistic in png.metadata["reduction"]
        values, seen = reduce_layer(layer, observed, k, statistic=statistic)
        np.testing.assert_array_equal(png.data, layer_rgba(values, seen, cmap=cmap, vmin=0.0, vmax=vmax))


def test_png_of_a_small_map_is_full_resolution_and_enlarged(small_map, tmp_path):
    png = read_map_png(export("png", small_map, tmp_path, max_pixels=1000)[0])
    assert png.downsample_factor == 1 and png.metadata["reduction"] == "none"
    assert png.data.shape[:2] == (300, 410) and png.pixel_size_m == RESOLUTION_M
    with Image.open(tmp_path / "map_mean.png") as image:
        assert "overview" not in image.text["Description"]


def test_read_map_png_names_a_png_without_its_record(tmp_path):
    Image.new("RGB", (20, 10)).save(tmp_path / "plain.png")
    with pytest.raises(DataError, match=r"plain\.png: has no 'radarmap' text chunk"):
        read_map_png(tmp_path / "plain.png")
    with pytest.raises(DataError, match=r"missing\.png: no such file"):
        read_map_png(tmp_path / "missing.png")


# --- nav2 ------------------------------------------------------------------------------------

def test_nav2_map_of_a_large_map_reads_back_the_exporters_pixels(large_map, tmp_path):
    export("nav2", large_map, tmp_path)
    nav2 = read_nav2_map(tmp_path / "map.yaml")
    observed = large_map.observations > 0
    expected = np.full(large_map.spec.shape, 205, np.uint8)            # unknown, in grid order
    expected[observed & (large_map.mean > 0.65)] = 0
    expected[observed & (large_map.mean < 0.25)] = 254
    assert_equal(nav2.pixels, expected[::-1])         # the PGM: row 0 at the top
    with Image.open(tmp_path / "map.pgm") as image:                   # Pillow agrees with the reader
        assert_equal(np.asarray(image), nav2.pixels)
    cells = np.where(expected == 0, 100, np.where(expected == 254, 0, -1))
    assert_equal(nav2.cells, cells)
    assert nav2.spec == large_map.spec
    as_map = read_map(tmp_path / "map.yaml")
    assert_equal(as_map.observations > 0, cells >= 0)
    assert_equal(as_map.mean, np.where(cells == 100, 1.0, np.where(cells == 0, 0.0, 0.5)))


@pytest.mark.parametrize("damage, message", [
    (lambda d: (d / "map.yaml").unlink(), r"map\.yaml: no such file"),
    (lambda d: (d / "map.yaml").write_text("image: [unclosed\n"), r"map\.yaml: not a readable YAML file"),
    (lambda d: (d / "map.yaml").write_text("- a list\n"), r"map\.yaml: holds a list"),
    (lambda d: (d / "map.yaml").write_text("image: map.pgm\nresolution: 0.5\n"), r"map\.yaml: origin is None"),
    (lambda d: (d / "map.pgm").unlink(), r"map\.pgm: no such file; .*map\.yaml names it"),
    (lambda d: (d / "map.pgm").write_bytes(b"P5 10 10 255\n" + bytes(20)), r"map\.pgm: holds 20 pixels, expected"),
    (lambda d: (d / "map.pgm").write_bytes(b"GIF89a"), r"map\.pgm: not a binary PGM"),
])
def test_read_nav2_map_names_the_bad_file(small_map, tmp_path, damage, message):
    export("nav2", small_map, tmp_path)
    damage(tmp_path)
    with pytest.raises(DataError, match=message):
        read_nav2_map(tmp_path / "map.yaml")


# --- npz -------------------------------------------------------------------------------------

def test_npz_of_a_large_map_reads_back_equal(large_map, tmp_path):
    export("npz", large_map, tmp_path)
    assert_maps_equal(read_map(tmp_path / "map.npz"), large_map)


# --- map tiles -------------------------------------------------------------------------------

def observed_tiles(occupancy_map: OccupancyMap, tile_cells: int) -> set[tuple[int, int]]:
    """The tiles holding an observed cell, found tile by tile."""
    n_y, n_x = occupancy_map.spec.shape
    return {(tx, ty) for ty in range(math.ceil(n_y / tile_cells)) for tx in range(math.ceil(n_x / tile_cells))
            if (occupancy_map.observations[ty * tile_cells:(ty + 1) * tile_cells,
                                           tx * tile_cells:(tx + 1) * tile_cells] > 0).any()}


def test_a_tile_store_of_a_large_map_reads_back_equal(large_map, large_tiles):
    written, folder = large_tiles
    assert written == [folder]
    assert_maps_equal(read_map_tiles(folder), large_map)
    index = json.loads((folder / TILES_INDEX).read_text())
    assert index["shape"] == [N_Y, N_X] and index["tile_cells"] == TILE_CELLS and index["layers"] == ["log_odds"]
    assert index["arrays"]["mean"] == {"dtype": "<f8", "fill": 0.5}
    assert index["arrays"]["layer_log_odds"] == {"dtype": "<f4", "fill": 0.0}
    on_disk = {p.name for p in folder.iterdir()}
    assert on_disk == {TILES_INDEX} | {tile["file"] for tile in index["tiles"]}
    assert len(index["tiles"]) < math.ceil(N_Y / TILE_CELLS) * math.ceil(N_X / TILE_CELLS)   # some left out


def test_iter_map_tiles_visits_exactly_the_observed_tiles(large_map, large_tiles):
    visited = set()
    for tile_x, tile_y, spec, arrays in iter_map_tiles(large_tiles[1]):
        visited.add((tile_x, tile_y))
        rows = slice(tile_y * TILE_CELLS, (tile_y + 1) * TILE_CELLS)
        cols = slice(tile_x * TILE_CELLS, (tile_x + 1) * TILE_CELLS)
        assert_equal(arrays["mean"], large_map.mean[rows, cols])
        assert_equal(arrays["layer_log_odds"], large_map.layers["log_odds"][rows, cols])
        assert spec.shape == arrays["observations"].shape
        assert spec.origin_m == pytest.approx((ORIGIN_M[0] + cols.start * RESOLUTION_M,
                                               ORIGIN_M[1] + rows.start * RESOLUTION_M))
    assert visited == observed_tiles(large_map, TILE_CELLS)


def test_read_map_tiles_reads_a_window_in_metres(small_map, tmp_path):
    write_map_tiles(tmp_path / "tiles", small_map, tile_cells=64)
    x0, y0 = ORIGIN_M
    window = read_map_tiles(tmp_path / "tiles", region_m=(x0 + 10.0, x0 + 30.1, y0 - 5.0, y0 + 20.0))
    rows, cols = slice(0, 100), slice(50, 151)             # cells overlapping the window, clipped
    np.testing.assert_array_equal(window.mean, small_map.mean[rows, cols])
    np.testing.assert_array_equal(window.observations, small_map.observations[rows, cols])
    np.testing.assert_array_equal(window.layers["log_odds"], small_map.layers["log_odds"][rows, cols])
    assert window.spec.origin_m == pytest.approx((x0 + 10.0, y0)) and window.spec.shape == (100, 101)
    with pytest.raises(DataError, match=r"tiles: region_m .* does not overlap the map's extent"):
        read_map_tiles(tmp_path / "tiles", region_m=(x0 - 50.0, x0 - 10.0, y0, y0 + 1.0))


def test_tiles_of_a_map_without_observations(tmp_path):
    spec = GridSpec(resolution_m=0.5, size_m=(150.0, 40.0), origin_m=(3.0, -7.0))
    occupancy_map = OccupancyMap(spec, np.full(spec.shape, 0.3), np.full(spec.shape, 0.21),
                                 np.zeros(spec.shape, np.int32), "prior only", {})
    export("tiles", occupancy_map, tmp_path, tile_cells=64)
    assert [p.name for p in (tmp_path / "map_tiles").iterdir()] == [TILES_INDEX]
    index = json.loads((tmp_path / "map_tiles" / TILES_INDEX).read_text())
    assert index["tiles"] == [] and index["arrays"]["mean"]["fill"] == 0.3       # the map's own prior
    assert_maps_equal(read_map(tmp_path / "map_tiles"), occupancy_map)
    assert list(iter_map_tiles(tmp_path / "map_tiles")) == []


def test_tiles_of_a_fully_observed_map_are_all_written(tmp_path):
    spec = GridSpec(resolution_m=1.0, size_m=(70.0, 33.0), origin_m=(0.0, 0.0))
    mean = np.random.default_rng(5).random(spec.shape)
    occupancy_map = OccupancyMap(spec, mean, mean / 10, np.ones(spec.shape, np.int64), "v", {"flag": mean > 0.5})
    write_map_tiles(tmp_path / "tiles", occupancy_map, tile_cells=16)
    index = json.loads((tmp_path / "tiles" / TILES_INDEX).read_text())
    assert len(index["tiles"]) == 5 * 3 and index["arrays"]["mean"]["fill"] == 0.5
    assert index["arrays"]["layer_flag"] == {"dtype": "|b1", "fill": False}
    assert_maps_equal(read_map_tiles(tmp_path / "tiles"), occupancy_map)


def _remove(path):
    path.unlink()
    return path.name


def _write(path, text):
    path.write_text(text)
    return path.name


def _rewrite_index(folder, **changes):
    index = json.loads((folder / TILES_INDEX).read_text())
    index.update(changes)
    return _write(folder / TILES_INDEX, json.dumps(index))


def _reshape_tile(folder):
    path = min(folder.glob("tile_*.npz"))
    with np.load(path) as data:
        arrays = {name: data[name][:-1] for name in data.files}
    np.savez_compressed(path, **arrays)
    return path.name


def _corrupt_tile(folder):
    path = sorted(folder.glob("tile_*.npz"))[1]
    data = bytearray(path.read_bytes())
    data[len(data) // 2:len(data) // 2 + 64] = bytes(64)
    path.write_bytes(bytes(data))
    return path.name


def _remove_tile(folder):
    return _remove(max(folder.glob("tile_*.npz")))


@pytest.mark.parametrize("damage, message", [
    (lambda d: _remove(d / TILES_INDEX), "no such file; expected the index of a map tile folder"),
    (lambda d: _write(d / TILES_INDEX, "{not json"), "not a readable JSON file"),
    (lambda d: _rewrite_index(d, format_version=2), "format_version 2; this radarmap reads"),
    (lambda d: _rewrite_index(d, shape=[1, 2]), "makes .* cells, but shape is"),
    (lambda d: _rewrite_index(d, tiles=[{"tile_x": 99, "tile_y": 0, "file": "tile_x0099_y0000.npz"}]),
     "outside the"),
    (_remove_tile, "no such file; index.json lists it as tile"),
    (_corrupt_tile, "not a readable .npz file"),
    (_reshape_tile, r"mean has shape \(\d+, \d+\), expected \(\d+, \d+\) for tile"),
])
def test_a_damaged_tile_store_is_a_data_error_naming_the_file(small_map, tmp_path, damage, message):
    write_map_tiles(tmp_path / "tiles", small_map, tile_cells=64)
    name = damage(tmp_path / "tiles")
    with pytest.raises(DataError, match=f"tiles/{name}: .*{message}"):
        read_map_tiles(tmp_path / "tiles")
    with pytest.raises(DataError, match=f"tiles/{name}: .*{message}"):
        list(iter_map_tiles(tmp_path / "tiles"))


def test_a_failed_tile_export_leaves_nothing_behind(small_map, tmp_path, monkeypatch):
    calls = []

    def fail_on_the_fifth(member, array, **kwargs):
        calls.append(1)
        if len(calls) == 5:
            raise OSError("disk full")
        return write_array(member, array, **kwargs)

    write_array = np.lib.format.write_array
    monkeypatch.setattr(np.lib.format, "write_array", fail_on_the_fifth)
    with pytest.raises(OSError, match="disk full"):
        write_map_tiles(tmp_path / "tiles", small_map, tile_cells=64)
    assert list(tmp_path.iterdir()) == []


def test_a_tile_export_replaces_a_tile_folder_but_nothing_else(small_map, tmp_path):
    write_map_tiles(tmp_path / "tiles", synthetic_map(100, 120, seed=9), tile_cells=32)
    write_map_tiles(tmp_path / "tiles", small_map, tile_cells=64)
    assert_maps_equal(read_map_tiles(tmp_path / "tiles"), small_map)
    assert [p.name for p in tmp_path.iterdir()] == ["tiles"]
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match="other: is a folder that is not empty and holds no index.json"):
        write_map_tiles(tmp_path / "other", small_map)
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_tiles_exporter_parameters_are_checked(small_map):
    with pytest.raises(radarmap.ConfigError, match="exporter.tile_cells: must be in"):
        exporter("tiles", small_map, tile_cells=3)


def test_read_map_says_what_it_expected(tmp_path):
    (tmp_path / "map.txt").write_text("x")
    with pytest.raises(DataError, match=r"map\.txt: expected a map \.npz, a map tile folder"):
        read_map(tmp_path / "map.txt")
    with pytest.raises(DataError, match=r"nothing\.npz: no such file"):
        read_map(tmp_path / "nothing.npz")
    with pytest.raises(DataError, match="no such file; expected the index of a map tile folder"):
        read_map(tmp_path)


def test_read_arrays_reports_a_truncated_npz(small_map, tmp_path):
    export("npz", small_map, tmp_path)
    data = (tmp_path / "map.npz").read_bytes()
    (tmp_path / "map.npz").write_bytes(data[:len(data) // 2])
    with pytest.raises(DataError, match=r"map\.npz: not a readable \.npz file"):
        read_map_npz(tmp_path / "map.npz")
