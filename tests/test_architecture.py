"""The shape of the code: an acyclic import graph, one table of kinds, a host without plugins' subjects."""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import inspect
import re
from pathlib import Path

import numpy as np
import pytest
import radarmap
from conftest import REPO
from radarmap import components, hookspecs
from radarmap.kinds import KINDS
from radarmap.pipeline import build_pipeline
from radarmap.plugin_manager import PluginHost, hook_names
from radarmap.registry import Registry

FRAMEWORK = REPO / "framework" / "radarmap"
PLUGINS = REPO / "plugins" / "radarmap_plugins"


def module_name(path: Path, root: Path, package: str) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([package, *parts])


def imported_modules(path: Path, name: str, known: set[str]) -> set[str]:
    """Every module of ``known`` that ``path`` imports anywhere: at the top, in functions, under TYPE_CHECKING."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            submodules = {f"{target}.{alias.name}" for alias in node.names}
            found.update(submodules & known)
            if not submodules <= known:        # `from . import se2` imports a submodule, not the package
                found.add(target)
    return {module for module in found if module in known and module != name}


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    files = {module_name(path, root, package): path for path in root.rglob("*.py")}
    return {name: imported_modules(path, name, set(files)) for name, path in files.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for child in sorted(graph[node]):
            if state.get(child) == 1:
                return stack[stack.index(child):] + [child]
            if child not in state and (cycle := visit(child)):
                return cycle
        state[node] = 2
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_graph_finder_sees_a_cycle_through_a_type_checking_import(tmp_path):
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from .b import x\n")
    (package / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import y\n")
    assert find_cycle(import_graph(package, "pkg")) == ["pkg.a", "pkg.b", "pkg.a"]


def test_the_import_graph_of_radarmap_is_acyclic():
    graph = import_graph(FRAMEWORK, "radarmap")
    assert len(graph) > 25 and "radarmap.pipeline" in graph["radarmap.run"]
    assert find_cycle(graph) is None


def test_the_framework_holds_no_plugins_subject():
    """The Navtech wire protocol and its emulator live in the navtech plugin, not in the host."""
    offenders = [str(path.relative_to(REPO)) for path in FRAMEWORK.rglob("*.py")
                 if re.search(r"colossus|emulat", path.read_text(encoding="utf-8"), re.IGNORECASE)]
    assert offenders == []


def test_built_in_plugins_import_only_the_public_api():
    public = {"radarmap", "radarmap.se2", "radarmap.geometry", "radarmap.projection", "radarmap.metrics",
              "radarmap.mapio", "radarmap.files", "radarmap.formats", "radarmap.formats.oxford",
              "radarmap.components", "radarmap.kinds", "radarmap.trajectory", "radarmap.trajectory_metrics"}
    private = set()
    for path in PLUGINS.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and not node.level else [])
            private.update(f"{path.relative_to(REPO)}: {n}" for n in names
                           if n and n.split(".")[0] == "radarmap" and n not in public)
    assert private == set()


def _kind_words() -> set[str]:
    return {word for kind in KINDS for word in (kind.name, kind.key, kind.hook)}


def _tables_naming_kinds(path: Path) -> list[str]:
    """Literal tuples, lists, sets and dict keys holding two or more kind names."""
    words = _kind_words()
    tables = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        elements = (node.elts if isinstance(node, (ast.Tuple, ast.List, ast.Set))
                    else node.keys if isinstance(node, ast.Dict) else [])
        named = [e.value for e in elements if isinstance(e, ast.Constant) and e.value in words]
        if len(named) >= 2:
            tables.append(f"{path.name}:{node.lineno}: {named}")
    return tables


def test_the_kinds_are_named_in_one_table_only(tmp_path):
    decoy = tmp_path / "decoy.py"
    decoy.write_text('SLOTS = ("noise_model", "detector")\n')
    assert _tables_naming_kinds(decoy)                       # the check sees a second table
    tables = [t for path in FRAMEWORK.rglob("*.py") if path.name != "kinds.py" for t in _tables_naming_kinds(path)]
    assert tables == []


def test_every_kind_has_its_hook_and_protocol_and_every_registration_hook_a_kind():
    registration = {name for name in hook_names() if name not in
                    {"radarmap_commands", "radarmap_run_started", "radarmap_scan_done", "radarmap_run_finished"}}
    assert registration == {kind.hook for kind in KINDS}
    for kind in KINDS:
        assert kind.protocol.__module__ == "radarmap.components"
        assert f"radarmap.components.{kind.protocol.__name__}" in inspect.getdoc(getattr(hookspecs, kind.hook)) \
            or f"components.{kind.protocol.__name__}" in inspect.getdoc(getattr(hookspecs, kind.hook))


def test_every_built_in_component_once_built_is_an_instance_of_its_kinds_protocol(tmp_path):
    """Built with its defaults (the file readers with an empty folder): data members such as a
    detector's ``pfa`` exist only on the instance."""
    host = PluginHost(load_entrypoints=False)
    needs_files = {"oxford": {"path": str(tmp_path)}, "radiate": {"path": str(tmp_path)},
                   "boreas": {"path": str(tmp_path)}, "rosbag": {"path": str(tmp_path / "x.bag")}}
    built = 0
    for kind in KINDS:
        for name in Registry(kind.name, host).names():
            try:
                component = radarmap.create(kind.name, {"type": name, **needs_files.get(name, {})}, host=host)
            except radarmap.DataError:
                continue                            # a reader refusing an empty folder: nothing to check
            except radarmap.ConfigError as error:   # the same, reported as a config error
                assert "path" in str(error), error
                continue
            assert isinstance(component, kind.protocol), (kind.name, name)
            built += 1
    assert built >= 17


@dataclasses.dataclass(frozen=True)
class NoParams:
    pass


def test_a_class_without_its_kinds_method_is_refused_naming_the_protocol():
    class Half:
        name = "half"
        Params = NoParams

        def __init__(self, params, *, context):
            pass

        def update(self, measurements):
            pass

    plugin = type("P", (), {"radarmap_filters": radarmap.hookimpl(lambda self: [Half])})()
    host = PluginHost(load_entrypoints=False, plugins=[plugin])
    with pytest.raises(radarmap.PluginError, match=r"lacks the method\(s\) mean_at, map that every filter has "
                                                   r"\(radarmap\.components\.Filter\)"):
        Registry("filter", host)


def test_a_detector_without_pfa_is_refused_once_built():
    class NoPfa:
        name = "no_pfa"
        Params = NoParams

        def __init__(self, params, *, context):
            pass

        def detect(self, power):
            pass

        def pd(self, snr, detections=None):
            pass

    plugin = type("P", (), {"radarmap_detectors": radarmap.hookimpl(lambda self: [NoPfa])})()
    host = PluginHost(load_entrypoints=False, plugins=[plugin])
    with pytest.raises(radarmap.PluginError, match=r"detector 'no_pfa' has no pfa once built"):
        radarmap.create("detector", "no_pfa", host=host)


def test_capabilities_are_protocols_the_components_answer():
    host = PluginHost(load_entrypoints=False)
    weibull = radarmap.create("noise_model", {"type": "weibull"}, host=host)
    exponential = radarmap.create("noise_model", "exponential", host=host)
    assert isinstance(weibull, radarmap.Reports) and not isinstance(exponential, radarmap.Reports)
    assert isinstance(radarmap.create("detector", "os", host=host), radarmap.EstimatesNoise)
    for capability in components.CAPABILITIES:
        assert getattr(capability, "_is_runtime_protocol", False), capability


def test_component_streams_depend_on_the_seed_and_the_key_alone():
    from radarmap import kinds

    assert kinds.component_seed(7, "detector").entropy == [7, kinds.stable_id("detector")]
    assert kinds.stable_id("detector") == int.from_bytes(hashlib.sha256(b"detector").digest()[:16], "little")
    a = radarmap.component_rng(7, "detector").random(4)
    assert not (radarmap.component_rng(7, "likelihood").random(4) == a).any()
    assert not (radarmap.component_rng(8, "detector").random(4) == a).any()
    # the pipeline gives each component exactly that stream: nothing depends on the kinds' order
    config = {"seed": 7, "source": {"type": "simulator", "n_scans": 1}, "noise_model": "exponential",
              "detector": "fixed", "likelihood": "fixed_pd", "filter": {"type": "particle", "n_particles": 8}}
    before = build_pipeline(radarmap.read_config(config)).pipeline.filter.rng.random(4)
    after = radarmap.component_rng(7, "filter").random(4)
    np.testing.assert_array_equal(before, after)


def test_a_source_whose_params_do_not_inherit_source_params_is_refused_saying_why():
    class Bare:
        name = "bare"
        Params = NoParams

        def __init__(self, params, *, context):
            self.n_scans_yielded = 0

        def __iter__(self):
            return iter(())

    plugin = type("P", (), {"radarmap_sources": radarmap.hookimpl(lambda self: [Bare])})()
    with pytest.raises(radarmap.PluginError, match=r"a source's `Params` must inherit from radarmap.SourceParams "
                                                   r"so that every source takes `max_scans`, `on_bad_scan`"):
        Registry("source", PluginHost(load_entrypoints=False, plugins=[plugin]))


def test_importable_finds_an_optional_library_without_importing_it(monkeypatch):
    """The registration hooks' one check of an optional library (three copies of it before)."""
    import sys

    assert radarmap.importable("numpy") and not radarmap.importable("no_such_library_here")
    monkeypatch.setitem(sys.modules, "numpy_stand_in", None)           # `import numpy_stand_in` fails
    assert not radarmap.importable("numpy_stand_in")
    monkeypatch.delitem(sys.modules, "json", raising=False)
    assert radarmap.importable("json") and "json" not in sys.modules
