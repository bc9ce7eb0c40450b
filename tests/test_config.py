"""Configuration: YAML semantics, validation before any data is read, messages, overrides."""

from __future__ import annotations

import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from radarmap import ConfigError
from radarmap.config import (
    RawConfig,
    apply_overrides,
    load_config,
    locate_config,
    packaged_configs,
    parse_yaml,
)
from radarmap.pipeline import build_pipeline

BASE = {
    "source": {"type": "simulator", "scene": "carpark", "n_scans": 2},
    "noise_model": {"type": "exponential"},
    "detector": {"type": "fixed", "pfa": 1e-4},
    "likelihood": {"type": "fixed_pd"},
    "filter": {"type": "binary_bayes"},
}


def build(data, host=None, base_dir=None, **kw):
    return build_pipeline(RawConfig(data, base_dir, "test.yaml"), host=host, **kw)


def with_(slot, **changes):
    data = {k: dict(v) for k, v in BASE.items()}
    data[slot].update(changes)
    return data


def message(data, host) -> str:
    with pytest.raises(ConfigError) as info:
        build(data, host)
    return str(info.value)


def test_scientific_notation_is_a_float_and_safe_load_is_untouched():
    assert parse_yaml("a: 1e-3\nb: 2E+5\nc: 1.0e-6\nd: -e5\ne: .5e1", "t") == {
        "a": 0.001, "b": 200000.0, "c": 1e-6, "d": "-e5", "e": 5.0}
    assert yaml.safe_load("a: 1e-3") == {"a": "1e-3"}


def test_yaml_cannot_construct_python_objects():
    with pytest.raises(ConfigError, match=r"t:1:4: invalid YAML: .*cannot construct Python objects"):
        parse_yaml("a: !!python/object/apply:os.system ['echo hi']", "t")


def test_repeated_key_is_an_error_with_its_line():
    with pytest.raises(ConfigError, match=r"t:3:1: invalid YAML: duplicate key 'seed'"):
        parse_yaml("seed: 1\ngrid: {}\nseed: 2\n", "t")


def test_a_list_or_mapping_as_a_key_is_an_error_with_its_line():
    with pytest.raises(ConfigError, match=r"t:2:3: invalid YAML: a key that is a list \(line 2\); expected a name"):
        parse_yaml("seed: 1\n? [a, b]\n: 1\n", "t")
    with pytest.raises(ConfigError, match=r"a key that is a dict"):
        parse_yaml("x: {{a: 1}: 2}\n", "t")


def test_the_effective_config_of_every_default_builds_again():
    """Every value `radarmap check` prints can be written back (the weibull model's open upper
    fit range was an infinity, which a config refuses)."""
    weibull = build(with_("noise_model", type="weibull")).effective_config
    assert weibull["noise_model"]["fit_max_range_m"] is None
    assert build(weibull).effective_config["noise_model"] == weibull["noise_model"]


def test_yaml_syntax_error_names_file_line_and_column(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("source: {type: simulator\ndetector: [\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml:\d+:\d+: invalid YAML"):
        load_config(path)


def test_unknown_top_level_key_suggests(host):
    assert message({**BASE, "detecter": {}}, host).startswith(
        "detecter: unknown top-level key (did you mean 'detector'?) in test.yaml; accepted: seed, source,")


def test_missing_slot(host):
    data = dict(BASE)
    del data["filter"]
    assert message(data, host).startswith("filter: missing in test.yaml")


def test_unknown_component_lists_available_and_suggests(host):
    assert message(with_("detector", type="fixd"), host) == (
        "detector.type: unknown detector 'fixd' (did you mean 'fixed'?); available: ca, fixed, go, os, so")
    assert message(with_("filter", type="octomap"), host) == (
        "filter.type: unknown filter 'octomap'; available: binary_bayes, evidential, moment, particle")
    data = with_("detector")
    del data["detector"]["type"]
    assert message(data, host).startswith("detector.type: unknown detector (missing); available: ca, fixed,")
    data["detector"]["tpye"] = "os"
    assert message(data, host) == ("detector.type: missing; detector has 'tpye': a misspelt 'type'? "
                                   "(one of ca, fixed, go, os, so)")


def test_unknown_parameter_suggests_and_lists(host):
    assert message(with_("detector", pfaa=1e-3), host) == (
        "detector.pfaa: unknown parameter (did you mean 'pfa'?); accepted: noise_power, pfa")


@pytest.mark.parametrize("slot, key, value, expected", [
    ("detector", "pfa", "abc", "detector.pfa: expected a number, got 'abc'"),
    ("detector", "pfa", "1e-3x", "detector.pfa: expected a number, got '1e-3x'"),
    ("detector", "pfa", "0.001", "detector.pfa: expected a number, got '0.001' (write numbers without quotes)"),
    ("detector", "pfa", True, "detector.pfa: expected a number, got True"),
    ("detector", "pfa", 2.0, "detector.pfa: must be in (0, 1), got 2.0"),
    ("detector", "noise_power", -1.0, "detector.noise_power: must be in (0, inf], got -1.0"),
    ("source", "n_scans", 2.5, "source.n_scans: expected an integer or 'scene', got 2.5"),
    ("source", "scene", "car_park", "source.scene: unknown value 'car_park' (did you mean 'carpark'?); "
                                    "expected one of carpark, single_bearing, town"),
    ("source", "max_scans", 0, "source.max_scans: must be in [1, inf], got 0"),
    ("filter", "clamp_min", 0.7, "filter.clamp_min: 0.7 is above p_prior 0.5"),
])
def test_bad_values_name_the_key(host, slot, key, value, expected):
    assert message(with_(slot, **{key: value}), host) == expected


def test_grid_and_output_are_validated(host):
    assert message({**BASE, "grid": {"resolution_m": 0}}, host) == "grid.resolution_m: must be in (0, inf], got 0.0"
    assert message({**BASE, "grid": {"size_m": [10.0]}}, host) == (
        "grid.size_m: expected a list of 2 values, got 1: [10.0]")
    assert message({**BASE, "output": {"exporters": ["npz", "pdf"]}}, host).startswith(
        "output.exporters[1].type: unknown exporter 'pdf'; available: nav2, npz, png")
    assert message({**BASE, "seed": -1}, host) == "seed: must be a non-negative integer, got -1"
    assert message({**BASE, "seed": "x"}, host) == "seed: expected an integer, got 'x'"


def test_missing_required_parameter(host):
    data = dict(BASE, source={"type": "oxford"})
    assert message(data, host) == "source.path: missing required parameter"


def test_source_checks_paths_before_reading_data(host, tmp_path):
    data = dict(BASE, source={"type": "oxford", "path": str(tmp_path / "nowhere")})
    assert "source.path: " in message(data, host) and "is not a folder" in message(data, host)


def test_effective_config_fills_every_default_and_rebuilds_identically(host):
    assembly = build(BASE, host)
    effective = assembly.effective_config
    assert effective["detector"] == {"type": "fixed", "pfa": 1e-4, "noise_power": None}
    assert effective["filter"] == {"type": "binary_bayes", "p_prior": 0.5, "clamp_min": 0.1192, "clamp_max": 0.971}
    assert effective["source"]["n_bins"] == 576 and effective["source"]["resolution_m"] == 0.175
    assert effective["grid"] == {"resolution_m": 0.25, "size_m": None, "origin_m": None, "block_cells": 64,
                                 "max_memory_gb": None}             # grows with the drive
    again = build(yaml.safe_load(yaml.safe_dump(effective)), host).effective_config
    assert again == effective


def test_overrides(host):
    raw = RawConfig({k: dict(v) for k, v in BASE.items()}, None, "t")
    raw = apply_overrides(raw, ["detector.pfa=1e-5", "grid.resolution_m=0.5", "filter.clamp_min=null",
                                "output.exporters=[npz]", "seed=3"])
    effective = build_pipeline(raw, host=host).effective_config
    assert effective["detector"]["pfa"] == 1e-5 and isinstance(effective["detector"]["pfa"], float)
    assert effective["grid"]["resolution_m"] == 0.5
    assert effective["filter"]["clamp_min"] is None
    assert [e["type"] for e in effective["output"]["exporters"]] == ["npz"]
    assert effective["seed"] == 3


def test_override_switches_a_component_and_reports_bad_keys():
    raw = RawConfig({"detector": "fixed"}, None, "t")
    assert apply_overrides(raw, ["detector.pfa=1e-3"]).data["detector"] == {"type": "fixed", "pfa": 1e-3}
    with pytest.raises(ConfigError, match=r"--set 'detector.pfa': expected KEY=VALUE"):
        apply_overrides(raw, ["detector.pfa"])
    with pytest.raises(ConfigError, match=r"detectr.pfa: unknown top-level key 'detectr' \(did you mean 'detector'\?\)"):
        apply_overrides(raw, ["detectr.pfa=1"])
    with pytest.raises(ConfigError, match=r"seed: is 0, not a mapping; cannot set seed.x"):
        apply_overrides(RawConfig({"seed": 0}, None, "t"), ["seed.x=1"])


def test_relative_paths_follow_the_config_file_but_overrides_follow_the_cwd(host, tmp_path, monkeypatch):
    log = tmp_path / "configs" / "logs" / "a"
    (log / "radar").mkdir(parents=True)
    (log / "radar" / "1.png").write_bytes(b"")
    config = tmp_path / "configs" / "x.yaml"
    config.write_text(yaml.safe_dump(dict(BASE, source={"type": "oxford", "path": "logs/a", "poses": "identity"})))
    assembly = build_pipeline(load_config(config), host=host)
    assert assembly.effective_config["source"]["path"] == str(log.resolve())
    monkeypatch.chdir(tmp_path)
    raw = apply_overrides(load_config(config), ["source.path=configs/logs/a"])
    assert build_pipeline(raw, host=host).effective_config["source"]["path"] == str(log.resolve())


def test_packaged_configs_are_found_by_name_and_all_build(host):
    names = packaged_configs()
    assert {"default", "oxford", "single_bearing"} <= set(names)
    assert locate_config(None) == names["default"]
    assert locate_config("single_bearing") == names["single_bearing"]
    with pytest.raises(ConfigError, match=r"singel_bearing: no such config file.*did you mean 'single_bearing'"):
        locate_config("singel_bearing")
    for name, path in names.items():
        beside = load_config(path).base_dir / "../../shared/data/real"
        if name in ("oxford", "radiate", "recommended") and not beside.exists():
            continue                       # real data are not part of the repository
        build_pipeline(load_config(path), host=host)


def test_an_installed_copys_packaged_configs_find_the_data_beside_the_repository(tmp_path):
    """After a plain pip install the packaged configs are in site-packages, and their paths to
    the data beside the repository (../../shared/data/real from configs/) led into site-packages:
    `radarmap run recommended` from the repository's root found no data."""
    from radarmap.config import base_for

    installed = tmp_path / "site-packages" / "radarmap" / "configs"
    checkout, root = tmp_path / "repo" / "configs", tmp_path / "repo"
    for folder in (installed, checkout):
        folder.mkdir(parents=True)
    (root / "pyproject.toml").write_text("")
    assert base_for(installed, installed, root) == checkout                 # run from the repository's root
    assert base_for(installed, installed, tmp_path) == installed            # elsewhere: as before
    assert base_for(checkout, checkout, tmp_path) == checkout               # a source checkout: its own folder
    assert base_for(tmp_path, installed, root) == tmp_path                  # a user's file: its own folder
    for name in ("oxford", "radiate", "recommended"):
        raw = load_config(packaged_configs()[name])
        assert (raw.base_dir / "../../shared/data/real").resolve() == (Path(__file__).resolve().parents[2] / "shared"
                                                                          / "data" / "real")


def test_config_file_that_is_not_a_mapping(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text(textwrap.dedent("""\
        - source
        - detector
    """))
    with pytest.raises(ConfigError, match=r"list\.yaml: expected a mapping of seed, source, .* got list"):
        load_config(path)


def test_yaml_merge_keys_and_non_finite_numbers(host):
    data = parse_yaml("base: &b {type: fixed, pfa: 1.0e-3}\ndetector: {<<: *b, pfa: 1.0e-4}", "t")
    assert data["detector"] == {"type": "fixed", "pfa": 1e-4}
    assert message(with_("detector", pfa="nan"), host) == "detector.pfa: expected a number, got 'nan'"
    assert message(with_("detector", pfa=float("inf")), host) == "detector.pfa: expected a finite number, got inf"


@pytest.mark.parametrize("overrides, expected", [
    (["detector={type: os, n_train: 10}", "detector.type=ca"], {"type": "ca", "n_train": 20}),
    (["detector.pfa=1e-3", "detector=os"], {"type": "os", "pfa": 1e-3}),
    (["detector.pfa=1e-3", "detector.type=os"], {"type": "os", "pfa": 1e-3}),
    (["detector.n_train=12", "detector={type: so, pfa: 1e-2}"], {"type": "so", "pfa": 1e-2, "n_train": 12}),
    (["detector.type=os", "detector=ca"], {"type": "ca"}),                         # the later switch wins
    (["detector.pfa=1e-4", "detector={type: os, pfa: 1e-3}"], {"type": "os", "pfa": 1e-3}),
    (["detector.type=os", "detector.pfa=1e-3", "detector.type=os"], {"type": "os", "pfa": 1e-3}),
])
def test_a_whole_slot_given_with_set_is_a_type_switch_like_its_type(overrides, expected):
    """Overrides apply in their order; a switch (type or whole slot) applies again the
    parameters given for the slot before it, unless it names them itself. Before, a whole slot
    was applied among the parameters, after every type override: a later detector.type was
    lost, and detector=os dropped a Pfa given before it (a sweep over detector=ca,os and
    detector.pfa ran every configuration at the default Pfa, under ids that said otherwise)."""
    import radarmap

    effective = radarmap.check("default", overrides=overrides)["detector"]
    assert {k: effective[k] for k in expected} == expected


def test_exporter_file_names_stay_in_the_output_folder_and_do_not_collide(tmp_path):
    """A path in an exporter's file name wrote outside the output folder; one exporter's file
    under another's name (or run.json's) replaced it without a word. The built-in exporters name
    their files from their parameters, so a collision is refused before any scan is read (before:
    only once the whole log was mapped, and the map was lost with the error)."""
    import radarmap

    for bad in ("../../escaped.npz", "sub/map.npz", "", ".."):
        with pytest.raises(ConfigError, match=r"output.exporters\[0\].filename: must be a plain file name"):
            radarmap.check("default", overrides=[f"output.exporters=[{{type: npz, filename: '{bad}'}}]"])
    for exporters, message in [
        ("[{type: npz, filename: run.json}]", "'npz' writes run.json, which the run writes too"),
        ("[{type: npz, filename: map.yaml}, nav2]", "'nav2' writes map.yaml, which exporter 'npz' writes too"),
        ("[{type: npz, filename: checkpoint.npz}]", "'npz' writes checkpoint.npz, which the run writes too"),
        ("[{type: tiles, folder: map_mean.png}, png]", "'png' writes map_mean.png, which exporter 'tiles' writes too"),
        ("[{type: nav2, basename: trajectory}, {type: png, prefix: trajectory.tum}]", None),
    ]:
        overrides = [f"output.exporters={exporters}"]
        if message is None:
            radarmap.check("default", overrides=overrides)
            continue
        with pytest.raises(ConfigError, match=re.escape(message)):
            radarmap.check("default", overrides=overrides)
        with pytest.raises(ConfigError, match=re.escape(message)):
            radarmap.run("default", overrides=["source.n_scans=2", *overrides], out=tmp_path / "a")
    assert not (tmp_path / "a").exists()


@pytest.mark.parametrize("exporters", [
    "[npz, png, nav2, tiles]",
    "[{type: npz, filename: m.npz}, {type: png, prefix: p}, {type: nav2, basename: n}, {type: tiles, folder: t}]",
])
def test_the_built_in_exporters_name_the_files_they_write(tmp_path, exporters):
    """The names an exporter gives before the run are the ones it writes (the early check
    rests on them)."""
    import radarmap

    overrides = ["source.n_scans=2", f"output.exporters={exporters}"]
    built = build_pipeline(radarmap.read_config("default", overrides)).exporters
    assert all(isinstance(exporter, radarmap.NamesOutputs) for exporter in built)
    record = radarmap.run("default", overrides=overrides, out=tmp_path).record
    assert [name for exporter in built for name in exporter.output_names()] == record["outputs"][:-2]
    assert record["outputs"][-2:] == ["trajectory.tum", "run.json"]


def test_an_exporter_that_does_not_name_its_files_is_checked_as_it_exports(tmp_path):
    import radarmap
    from radarmap.plugin_manager import PluginHost

    class Quiet:
        name = "quiet"

        @dataclass(frozen=True)
        class Params:
            pass

        def __init__(self, params, *, context):
            pass

        def export(self, occupancy_map, directory):
            (directory / "map.npz").write_bytes(b"x")
            return [directory / "map.npz"]

    plugin = type("P", (), {"radarmap_exporters": radarmap.hookimpl(lambda self: [Quiet])})()
    host = PluginHost(plugins=[plugin])
    assert not isinstance(Quiet(Quiet.Params(), context=None), radarmap.NamesOutputs)
    overrides = ["source.n_scans=2", "output.exporters=[npz, quiet]"]
    radarmap.check("default", overrides=overrides, host=host)
    with pytest.raises(ConfigError, match=re.escape("'quiet' writes map.npz, which exporter 'npz' writes too")):
        radarmap.run("default", overrides=overrides, out=tmp_path / "q", host=host)
    assert not (tmp_path / "q" / "map.npz").exists()


def test_a_bounded_grid_beyond_the_memory_limit_is_a_config_error_before_any_scan(tmp_path, capsys):
    """Exit status 3 promises a checkpoint to resume from; a grid whose layers do not fit when
    the filter is made has none (before: exit 3, and --resume found no checkpoint)."""
    from radarmap.cli import main

    assert main(["run", "default", "--quiet", "--set", "grid.max_memory_gb=0.01", "--out", str(tmp_path / "o")]) == 1
    assert "the grid does not fit before any scan" in capsys.readouterr().err


@pytest.mark.parametrize("override, message", [
    ("grid.size_m=[1e308, 1e308]", "grid.size_m: a grid of inf x inf cells is too large"),
    ("grid.resolution_m=1e-320", "grid.size_m: a grid of inf x inf cells is too large"),
    ("source={type: simulator, scene: town, speed_mps: 1e-300}", "source.speed_mps: drives scene 'town' once round"),
    ("source.noise_power_db=1e308", "source.noise_power_db: must be in [-300, 300]"),
])
def test_numbers_whose_results_overflow_are_config_errors(override, message):
    """Before, each passed or ended in an internal OverflowError (or, for the noise power, a
    plugin error at the first scan)."""
    import radarmap

    with pytest.raises(ConfigError, match=re.escape(message)):
        radarmap.check("default", overrides=[override])


def test_an_output_folder_under_home_is_expanded(tmp_path, monkeypatch):
    """output.dir: ~/maps made a folder named '~' in the working directory (paths given to a
    component were expanded; this one was not)."""
    import radarmap

    monkeypatch.setenv("HOME", str(tmp_path))
    assert build_pipeline(radarmap.read_config("default", ["output.dir=~/maps"])).output_dir == tmp_path / "maps"
