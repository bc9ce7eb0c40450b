"""The plugin host: registration, entry points, and the errors plugin authors see."""

from __future__ import annotations

import importlib
import inspect
import textwrap
import types
from dataclasses import dataclass
from pathlib import Path

import pytest
from radarmap import PluginError, hookimpl, hookspecs
from radarmap.kinds import KINDS
from radarmap.plugin_manager import BUILTIN_PLUGINS, PluginHost, hook_names
from radarmap.registry import Registry

REPO = Path(__file__).resolve().parents[1]


def plugin_module(name: str, **hooks) -> types.ModuleType:
    """A throwaway plugin module holding the given hook implementations."""
    module = types.ModuleType(name)
    for hook, function in hooks.items():
        setattr(module, hook, hookimpl(function))
    return module


class GoodDetector:
    name = "fixed"

    @dataclass(frozen=True)
    class Params:
        pfa: float = 1e-3

    def __init__(self, params, *, context):
        self.params = params

    def detect(self, power):
        raise NotImplementedError

    def pd(self, snr, detections=None):
        return snr


def test_builtins_register_through_the_hook_path(host):
    assert [p.name for p in host.plugins()] == list(BUILTIN_PLUGINS)
    names = {kind.name: Registry(kind.name, host).names() for kind in KINDS}
    assert names["source"] == ["boreas", "navtech", "oxford", "radiate", "rosbag", "simulator"]
    assert names["detector"] == ["ca", "fixed", "go", "os", "so"]
    assert names["noise_model"] == ["exponential", "rayleigh", "weibull"]
    assert names["likelihood"] == ["constant", "fixed_pd", "swerling1"]
    assert names["filter"] == ["binary_bayes", "evidential", "moment", "particle"]
    assert names["exporter"] == ["nav2", "npz", "png", "tiles"]
    entry = Registry("filter", host).get("binary_bayes", "filter.type")
    assert entry.plugin.name == "radarmap_plugins.filters"
    assert entry.plugin.distribution == "radarmap"


def test_every_hook_is_documented():
    for name in hook_names():
        doc = inspect.getdoc(getattr(hookspecs, name))
        assert doc and len(doc) > 60, f"hook {name} lacks a docstring"


def test_readme_names_every_hook_with_its_signature():
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    for name in hook_names():
        params = ", ".join(inspect.signature(getattr(hookspecs, name)).parameters)
        assert f"{name}({params})" in readme, f"README does not document {name}({params})"


def test_duplicate_name_names_both_providers():
    duplicate = plugin_module("dup_plugin", radarmap_detectors=lambda: [GoodDetector])
    host = PluginHost(load_entrypoints=False, plugins=[duplicate])
    with pytest.raises(PluginError) as info:
        Registry("detector", host)
    message = str(info.value)
    assert "detector 'fixed' is provided twice" in message
    assert "radarmap_plugins.detectors" in message and "dup_plugin" in message
    assert "FixedThresholdDetector" in message and "GoodDetector" in message


def test_unknown_hook_is_an_error_naming_the_plugin():
    typo = plugin_module("typo_plugin", radarmap_detector=lambda: [GoodDetector])
    with pytest.raises(PluginError, match=r"plugin 'typo_plugin'.*implements a hook radarmap does not define"):
        PluginHost(load_entrypoints=False, plugins=[typo])


def test_hook_implementation_with_an_unknown_argument():
    bad = plugin_module("args_plugin", radarmap_detectors=lambda registry: [GoodDetector])
    with pytest.raises(PluginError, match=r"plugin 'args_plugin'.*invalid hook implementation.*registry"):
        PluginHost(load_entrypoints=False, plugins=[bad])


@pytest.mark.parametrize("mutation, message", [
    ("instance", "expected a class \\(not an instance\\)"),
    ("no_name", "needs a class attribute `name`"),
    ("bad_name", "needs a class attribute `name`, a lowercase identifier"),
    ("no_params", "needs a nested dataclass `Params`"),
    ("mutable_params", "`Params` must be a frozen dataclass"),
    ("type_field", "may not have a field named 'type'"),
    ("no_method", "lacks the method\\(s\\) detect"),
])
def test_malformed_component_classes(mutation, message):
    attributes = dict(vars(GoodDetector))
    attributes.pop("__dict__", None)
    attributes.pop("__weakref__", None)
    if mutation == "no_name":
        attributes.pop("name")
    if mutation == "bad_name":
        attributes["name"] = "My-Detector"
    if mutation == "no_params":
        attributes.pop("Params")
    if mutation == "mutable_params":
        attributes["Params"] = dataclass(type("Params", (), {"__annotations__": {"pfa": float}, "pfa": 1e-3}))
    if mutation == "type_field":
        attributes["Params"] = dataclass(frozen=True)(type("Params", (), {"__annotations__": {"type": str},
                                                                          "type": "x"}))
    if mutation == "no_method":
        attributes.pop("detect")
    cls = type("Broken", (), attributes)
    returned = cls(cls.Params(), context=None) if mutation == "instance" else cls
    host = PluginHost(load_entrypoints=False, plugins=[plugin_module("broken", radarmap_detectors=lambda: [returned])])
    with pytest.raises(PluginError, match=message) as info:
        Registry("detector", host)
    assert "plugin 'broken'" in str(info.value)


def test_source_params_must_take_max_scans():
    class Source:
        name = "static"

        @dataclass(frozen=True)
        class Params:
            path: str = ""

        def __iter__(self):
            return iter(())

    host = PluginHost(load_entrypoints=False, plugins=[plugin_module("src", radarmap_sources=lambda: [Source])])
    with pytest.raises(PluginError, match="must inherit from radarmap.SourceParams"):
        Registry("source", host)


def test_a_hook_that_raises_is_attributed():
    def explode():
        raise RuntimeError("boom")

    host = PluginHost(load_entrypoints=False, plugins=[plugin_module("exploding", radarmap_filters=explode)])
    with pytest.raises(PluginError, match=r"plugin 'exploding'.*radarmap_filters raised RuntimeError: boom"):
        Registry("filter", host)


def _install_fake_distribution(tmp_path: Path, monkeypatch, module_source: str, name: str = "fake-dist",
                               version: str = "1.2.3") -> None:
    """A distribution on sys.path with an entry point in group radarmap, without pip."""
    module = f"fake_radarmap_plugin_{tmp_path.name.replace('-', '_')}"
    info = tmp_path / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(f"[radarmap]\nfake = {module}\n")
    (tmp_path / f"{module}.py").write_text(textwrap.dedent(module_source))
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()


GO_PLUGIN = """
    from dataclasses import dataclass
    from radarmap import hookimpl

    class Extra:
        name = "extra_detector"

        @dataclass(frozen=True)
        class Params:
            pfa: float = 1e-3

        def __init__(self, params, *, context):
            self.params = params

        def detect(self, power):
            raise NotImplementedError

        def pd(self, snr, detections=None):
            return snr

    @hookimpl
    def radarmap_detectors():
        return [Extra]
"""


def test_entry_point_plugin_is_loaded_with_its_distribution(tmp_path, monkeypatch):
    _install_fake_distribution(tmp_path, monkeypatch, GO_PLUGIN)
    host = PluginHost(load_entrypoints=True)
    entry = Registry("detector", host).get("extra_detector", "detector.type")
    assert (entry.plugin.name, entry.plugin.distribution, entry.plugin.version) == ("fake", "fake-dist", "1.2.3")


def test_environment_disables_and_narrows_entry_points(tmp_path, monkeypatch):
    _install_fake_distribution(tmp_path, monkeypatch, GO_PLUGIN)
    # the test session sets RADARMAP_DISABLE_PLUGIN_AUTOLOAD, so the default skips entry points
    assert "extra_detector" not in Registry("detector", PluginHost()).names()
    monkeypatch.delenv("RADARMAP_DISABLE_PLUGIN_AUTOLOAD")
    monkeypatch.setenv("RADARMAP_LOAD_PLUGINS", "some-other-dist")
    assert "extra_detector" not in Registry("detector", PluginHost()).names()
    monkeypatch.setenv("RADARMAP_LOAD_PLUGINS", "fake-dist")
    assert "extra_detector" in Registry("detector", PluginHost()).names()


def test_entry_point_that_fails_to_import(tmp_path, monkeypatch):
    _install_fake_distribution(tmp_path, monkeypatch, "import not_a_module_anywhere\n", name="broken-dist",
                               version="0.0.1")
    with pytest.raises(PluginError) as info:
        PluginHost(load_entrypoints=True)
    message = str(info.value)
    assert "plugin 'fake' (broken-dist 0.0.1) failed to import" in message
    assert "ModuleNotFoundError" in message and "not_a_module_anywhere" in message


@pytest.mark.parametrize("argv", [["run"], ["simulate", "--out", "x"], ["emulate", "log"]])
def test_a_broken_entry_point_is_reported_by_every_command(tmp_path, monkeypatch, capsys, argv):
    """Also by the commands plugins add (simulate, emulate), which the fallback parser lacks."""
    from radarmap.cli import main

    _install_fake_distribution(tmp_path, monkeypatch, "import not_a_module_anywhere\n", name="broken-dist",
                               version="0.0.1")
    monkeypatch.delenv("RADARMAP_DISABLE_PLUGIN_AUTOLOAD")
    assert main(argv) == 1
    assert "plugin error: plugin 'fake' (broken-dist 0.0.1) failed to import" in capsys.readouterr().err


# -- optional libraries, plugin commands, configured observers --------------------------------


def test_an_unavailable_component_says_what_to_install(capsys, tmp_path, monkeypatch):
    import radarmap
    import radarmap.cli
    from radarmap.cli import main

    missing = plugin_module("needs_lib", radarmap_sources=lambda: [radarmap.Unavailable("lidar_bag", "pylidar", "lidar")])
    host = PluginHost(load_entrypoints=False, plugins=[missing])
    registry = Registry("source", host)
    assert "lidar_bag" not in registry.names()
    with pytest.raises(radarmap.MissingExtra) as error:
        registry.get("lidar_bag", "source.type")
    assert str(error.value) == ("source.type: lidar_bag needs the optional package pylidar: "
                                "pip install 'radarmap[lidar]'")
    # the command line prints it as the one line, without a kind of error before it
    monkeypatch.setattr(radarmap.cli, "PluginHost", lambda: host)
    assert main(["run", "--set", "source.type=lidar_bag", "--out", str(tmp_path / "o")]) == 1
    assert capsys.readouterr().err == ("radarmap: source.type: lidar_bag needs the optional package pylidar: "
                                       "pip install 'radarmap[lidar]'\n")
    assert not (tmp_path / "o").exists()


def test_quiet_blocks_the_progress_plugin_by_name(tmp_path, monkeypatch, capsys):
    import json

    import radarmap.cli
    from radarmap.cli import PROGRESS_PLUGIN, main

    hosts = []
    monkeypatch.setattr(radarmap.cli, "PluginHost", lambda: hosts.append(PluginHost(load_entrypoints=False)) or hosts[-1])
    assert main(["run", "--quiet", "--set", "source.max_scans=1", "--set", "output.exporters=[npz]",
                 "--out", str(tmp_path)]) == 0
    host = hosts[0]
    assert host.pm.is_blocked(PROGRESS_PLUGIN) and not host.pm.has_plugin(PROGRESS_PLUGIN)
    assert all(impl.plugin_name != PROGRESS_PLUGIN for impl in host.pm.hook.radarmap_scan_done.get_hookimpls())
    plugins = [p["plugin"] for p in json.loads((tmp_path / "run.json").read_text())["plugins"]]
    assert PROGRESS_PLUGIN not in plugins and "radarmap_plugins.filters" in plugins
    assert capsys.readouterr().out == ""
    assert PluginHost(load_entrypoints=False).pm.has_plugin(PROGRESS_PLUGIN)      # blocked for that run only


def test_a_plugin_adds_a_command(capsys):
    from radarmap import cli

    def add(subparsers):
        parser = subparsers.add_parser("hello", help="say hello")
        parser.add_argument("--name", default="radar")
        parser.set_defaults(handler=lambda args: print(f"hello {args.name}") or 0)

    host = PluginHost(load_entrypoints=False, plugins=[plugin_module("greeter", radarmap_commands=add)])
    args = cli._parser(host).parse_args(["hello", "--name", "navtech"])
    assert args.handler(args) == 0
    assert capsys.readouterr().out == "hello navtech\n"


def test_a_plugin_command_without_handler_or_taking_a_name_is_a_plugin_error():
    from radarmap import cli

    nameless = plugin_module("nameless", radarmap_commands=lambda subparsers: subparsers.add_parser("x"))
    with pytest.raises(PluginError, match=r"plugin 'nameless' .*command 'x' has no handler"):
        cli._parser(PluginHost(load_entrypoints=False, plugins=[nameless]))
    taken = plugin_module("taker", radarmap_commands=lambda subparsers: subparsers.add_parser("run"))
    with pytest.raises(PluginError, match=r"plugin 'taker' .*radarmap_commands: .*run"):
        cli._parser(PluginHost(load_entrypoints=False, plugins=[taken]))


class Recorder:
    """An observer component, configured in YAML like any other."""

    name = "recorder"

    @dataclass(frozen=True)
    class Params:
        label: str = "r"

    events: list = []

    def __init__(self, params, *, context):
        self.params = params

    def run_started(self, info):
        Recorder.events.append(("start", self.params.label, info.components["detector"], info.expected_scans))

    def scan_done(self, step):
        Recorder.events.append(("scan", step.scan.index))

    def run_finished(self, summary):
        Recorder.events.append(("end", summary.scans_processed))


def test_configured_observers_see_the_run_and_are_in_the_effective_config(tmp_path):
    import radarmap

    Recorder.events = []
    host = PluginHost(load_entrypoints=False, plugins=[plugin_module("rec", radarmap_observers=lambda: [Recorder])])
    report = radarmap.run("default", overrides=["source.max_scans=2", "output.exporters=[npz]",
                                                "observers=[{type: recorder, label: a}]"],
                          out=tmp_path, host=host)
    assert Recorder.events == [("start", "a", "fixed", 2), ("scan", 0), ("scan", 1), ("end", 2)]
    assert report.record["config"]["observers"] == [{"type": "recorder", "label": "a"}]
    with pytest.raises(radarmap.ConfigError, match=r"observers\[0\].type: unknown observer 'recordr' "
                                                   r"\(did you mean 'recorder'\?\)"):
        radarmap.run("default", overrides=["observers=[recordr]"], out=tmp_path / "x", host=host)
