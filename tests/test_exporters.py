"""Exporters: the nav2 map round-trips through map_server's loading rules; npz is lossless."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from PIL import Image

import radarmap
from radarmap import BuildContext, GridSpec, OccupancyMap
from radarmap.mapio import read_map_npz


@pytest.fixture
def occupancy_map() -> OccupancyMap:
    grid = GridSpec(resolution_m=0.5, size_m=(3.0, 2.0), origin_m=(-1.0, 4.0))
    mean = np.array([[0.05, 0.2, 0.3, 0.5, 0.7, 0.99],
                     [0.9, 0.6, 0.66, 0.1, 0.5, 0.24],
                     [0.5, 0.5, 0.01, 0.8, 0.26, 0.64],
                     [0.3, 0.95, 0.5, 0.5, 0.4, 0.1]])
    observations = np.ones(grid.shape, int)
    observations[0, 3] = observations[2, 0] = 0
    return OccupancyMap(grid, mean, mean * (1 - mean), observations, "Bernoulli variance p(1-p)",
                        {"log_odds": np.log(mean / (1 - mean))})


def export(name, occupancy_map, directory, **params):
    context = BuildContext(grid=occupancy_map.spec, rng=np.random.default_rng(0))
    return radarmap.create("exporter", {"type": name, **params}, context=context).export(occupancy_map, directory)


def read_pgm(path):
    """A binary (P5) PGM parser written from the Netpbm specification, independent of Pillow."""
    data = path.read_bytes()
    fields, i = [], 0
    while len(fields) < 4:
        while data[i:i + 1].isspace():
            i += 1
        if data[i:i + 1] == b"#":
            while data[i:i + 1] not in (b"\n", b""):
                i += 1
            continue
        j = i
        while not data[j:j + 1].isspace():
            j += 1
        fields.append(data[i:j])
        i = j
    assert fields[0] == b"P5" and int(fields[3]) == 255
    width, height = int(fields[1]), int(fields[2])
    return np.frombuffer(data[i + 1:i + 1 + width * height], dtype=np.uint8).reshape(height, width)


def nav2_load(yaml_path):
    """nav2 map_server's loadMapFromFile for a trinary grayscale image: cell values 100, 0, -1,
    in grid order (row 0 at the bottom), with the origin of the bottom-left pixel."""
    meta = yaml.safe_load(yaml_path.read_text())
    pixels = read_pgm(yaml_path.parent / meta["image"])
    shade = pixels / 255.0
    occ = shade if meta["negate"] else 1.0 - shade
    cells = np.where(occ > meta["occupied_thresh"], 100, np.where(occ < meta["free_thresh"], 0, -1))
    return cells[::-1], meta


def test_nav2_round_trip(occupancy_map, tmp_path):
    written = export("nav2", occupancy_map, tmp_path)
    assert [p.name for p in written] == ["map.pgm", "map.yaml"]
    cells, meta = nav2_load(tmp_path / "map.yaml")
    assert meta["mode"] == "trinary" and meta["resolution"] == 0.5 and meta["origin"] == [-1.0, 4.0, 0.0]
    observed = occupancy_map.observations > 0
    expected = np.where(~observed, -1, np.where(occupancy_map.mean > 0.65, 100,
                                                np.where(occupancy_map.mean < 0.25, 0, -1)))
    np.testing.assert_array_equal(cells, expected)
    assert (cells == -1).sum() > 2       # unknown survives the round trip (nav2's own 0.25 would not)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "map.pgm")), read_pgm(tmp_path / "map.pgm"))


def test_nav2_thresholds_are_parameters(occupancy_map, tmp_path):
    export("nav2", occupancy_map, tmp_path, occupied_p=0.9, free_p=0.1, basename="strict")
    cells, _ = nav2_load(tmp_path / "strict.yaml")
    assert (cells == 100).sum() == 2 and (cells == 0).sum() == 2     # strict inequalities, as nav2
    with pytest.raises(radarmap.ConfigError, match="exporter.free_p: must be below occupied_p"):
        export("nav2", occupancy_map, tmp_path, occupied_p=0.3, free_p=0.4)


def test_npz_round_trip(occupancy_map, tmp_path):
    export("npz", occupancy_map, tmp_path)
    back = read_map_npz(tmp_path / "map.npz")
    assert back.spec == occupancy_map.spec and back.variance_meaning == occupancy_map.variance_meaning
    np.testing.assert_allclose(back.mean, occupancy_map.mean, rtol=1e-6)
    np.testing.assert_allclose(back.variance, occupancy_map.variance, rtol=1e-6)
    np.testing.assert_array_equal(back.observations, occupancy_map.observations)
    np.testing.assert_allclose(back.layers["log_odds"], occupancy_map.layers["log_odds"])


def test_png_images(occupancy_map, tmp_path):
    written = export("png", occupancy_map, tmp_path)
    assert [p.name for p in written] == ["map_mean.png", "map_variance.png"]
    for path in written:
        with Image.open(path) as image:
            assert image.format == "PNG" and image.width >= 300 and image.height >= 200
    assert not list(tmp_path.glob(".*tmp"))


def test_png_geometry_ignores_a_users_savefig_settings(occupancy_map, tmp_path):
    """A matplotlibrc's savefig.dpi or savefig.bbox would resize the image under its recorded
    data box: the exporter fixes both, so the files are the same with and without them."""
    import matplotlib

    (tmp_path / "plain").mkdir()
    (tmp_path / "styled").mkdir()
    plain = export("png", occupancy_map, tmp_path / "plain")
    with matplotlib.rc_context({"savefig.dpi": 150, "savefig.bbox": "tight", "savefig.facecolor": "black"}):
        styled = export("png", occupancy_map, tmp_path / "styled")
    for a, b in zip(plain, styled, strict=True):
        assert a.read_bytes() == b.read_bytes()


def test_png_variance_scale_ignores_nan_in_never_observed_cells(tmp_path):
    from radarmap.mapio import read_map_png

    grid = GridSpec(resolution_m=0.5, size_m=(20.0, 10.0), origin_m=(0.0, 0.0))
    mean, variance = np.full(grid.shape, np.nan), np.full(grid.shape, np.nan)
    observations = np.zeros(grid.shape, int)
    mean[:, :20], variance[:, :20], observations[:, :20] = 0.2, np.linspace(0.0, 0.01, 20), 1
    image = read_map_png(export("png", OccupancyMap(grid, mean, variance, observations, "x", {}), tmp_path)[1])
    row = image.data[image.data.shape[0] // 2, ::image.upsample_factor][:20, :3].astype(int)
    assert np.all(np.diff(row.sum(axis=1)[::4]) > 0), row[::4]      # the ramp, brighter along it


def _nav2_yaml(folder, image):
    (folder / "map.yaml").write_text(yaml.safe_dump({"image": image, "resolution": 0.5, "origin": [0.0, 0.0, 0.0],
                                                     "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196}))
    return folder / "map.yaml"


def test_a_colour_or_transparent_nav2_image_reads_as_map_server_reads_it(tmp_path):
    """map_server averages red, green and blue, and in trinary mode the opacity too; Pillow's
    grey conversion weights the colours (0.299, 0.587, 0.114) and drops the opacity, which made
    pure green unknown and a transparent near-white pixel free (map_server: occupied, unknown)."""
    from radarmap.mapio import read_nav2_map

    Image.fromarray(np.array([[[0, 255, 0], [255, 0, 0], [0, 0, 255], [254, 254, 254]]], dtype=np.uint8),
                    "RGB").save(tmp_path / "rgb.png")
    colour = read_nav2_map(_nav2_yaml(tmp_path, "rgb.png"))
    # mean 85 of 255: occupancy 0.667 > 0.65, occupied; near white free
    np.testing.assert_array_equal(colour.cells, [[100, 100, 100, 0]])
    Image.fromarray(np.array([[[254, 0], [254, 255]]], dtype=np.uint8), "LA").save(tmp_path / "la.png")
    transparent = read_nav2_map(_nav2_yaml(tmp_path, "la.png"))
    # (3 x 254 + 0) / 4 = 190.5 of 255: occupancy 0.253, between the thresholds: unknown
    np.testing.assert_array_equal(transparent.cells, [[-1, 0]])
    Image.fromarray(np.array([[0, 128, 255]], dtype=np.uint8), "L").save(tmp_path / "grey.png")
    np.testing.assert_array_equal(read_nav2_map(_nav2_yaml(tmp_path, "grey.png")).cells, [[100, -1, 0]])


def test_map_files_with_bad_values_are_errors_that_name_the_file(occupancy_map, tmp_path, monkeypatch):
    """Before, each of these ended in an "internal error" (a ParameterError, a TypeError, a
    ValueError of bincount's, Pillow's DecompressionBombError) that named no file."""
    from radarmap import DataError
    from radarmap.mapio import read_nav2_map, write_map_npz

    path = write_map_npz(tmp_path / "map.npz", occupancy_map)
    arrays = dict(np.load(path))
    for name, value, message in [("origin_m", np.array([np.nan, 0.0]), "origin_m: must be two finite numbers"),
                                 ("resolution_m", np.float64(np.inf), "resolution_m: must be finite"),
                                 ("mean", np.zeros((0, 5)), "size_m: must be positive")]:
        np.savez(tmp_path / "bad.npz", **{**arrays, name: value})
        with pytest.raises(DataError, match=rf"bad\.npz: .*{message}"):
            read_map_npz(tmp_path / "bad.npz")
    mean = arrays["mean"].copy()
    mean[1, 1] = np.nan                                   # an observed cell
    np.savez(tmp_path / "nan.npz", **{**arrays, "mean": mean})
    with pytest.raises(DataError, match=r"nan\.npz: mean is nan at the observed cell \(row 1, column 1\) and 0 more"):
        read_map_npz(tmp_path / "nan.npz")
    mean[1, 1] = 0.5
    mean[0, 3] = np.nan                                   # never observed: the reader takes it
    np.savez(tmp_path / "unobserved.npz", **{**arrays, "mean": mean})
    assert np.isnan(read_map_npz(tmp_path / "unobserved.npz").mean[0, 3])
    np.save(tmp_path / "array.npy", mean)
    (tmp_path / "array.npy").rename(tmp_path / "array.npz")
    with pytest.raises(DataError, match=r"array\.npz: a single \.npy array, expected an \.npz archive"):
        read_map_npz(tmp_path / "array.npz")
    Image.fromarray(np.zeros((10, 10), dtype=np.uint8) + 100, "P").save(tmp_path / "big.png")
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 10)    # 100 pixels: more than twice Pillow's limit
    with pytest.raises(DataError, match=r"big\.png: .*reads as a PGM"):
        read_nav2_map(_nav2_yaml(tmp_path, "big.png"))
