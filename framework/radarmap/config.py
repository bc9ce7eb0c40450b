"""Reading pipeline configurations: YAML with safe semantics, overrides, packaged configs.

A configuration is a mapping with the fixed top-level keys of
:data:`radarmap.kinds.TOP_LEVEL_KEYS`. Each component slot names its component with ``type:``; its other keys are that component's
``Params`` fields. Configs never name code to import: YAML tags that would construct Python
objects are refused, and components are chosen from the registered names only.
"""

from __future__ import annotations

import copy
import importlib.resources
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError
from .kinds import SINGLE, TOP_LEVEL_KEYS
from .params import check_range
from .typecheck import CommandLineValue, suggest

#: The config keys of the kinds with one component each (``source``, ``detector``, ...).
COMPONENT_SLOTS = tuple(kind.key for kind in SINGLE)
#: Those a config must name (the others have a default component).
REQUIRED_SLOTS = tuple(kind.key for kind in SINGLE if kind.default is None)


class ConfigLoader(yaml.SafeLoader):
    """PyYAML's safe loader, plus: ``1e-3`` is a float, and a repeated key is an error.

    PyYAML's own resolver (YAML 1.1) reads ``1e-3`` as the string ``'1e-3'``. The resolver is
    added to this subclass only; ``yaml.safe_load`` is unchanged.
    """

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue                    # merged keys (<<: *anchor) may be overridden
            key = self.construct_object(key_node, deep=True)
            try:
                hash(key)
            except TypeError:
                mark = key_node.start_mark
                raise yaml.constructor.ConstructorError(
                    None, None, f"a key that is a {type(key).__name__} (line {mark.line + 1}); expected a name",
                    mark) from None
            if key in seen:
                mark = key_node.start_mark
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (line {mark.line + 1})", mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def parse_yaml(text: str, source_name: str) -> Any:
    """Parse YAML text with :class:`ConfigLoader`; errors name ``source_name``, line and column."""
    try:
        return yaml.load(text, Loader=ConfigLoader)  # noqa: S506 -- ConfigLoader is a SafeLoader
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        position = f":{mark.line + 1}:{mark.column + 1}" if mark else ""
        problem = exc.problem or exc.context or "invalid YAML"
        if "could not determine a constructor" in str(exc):
            problem = f"{problem} (configs cannot construct Python objects)"
        raise ConfigError(f"{source_name}{position}: invalid YAML: {problem}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source_name}: invalid YAML: {exc}") from exc


@dataclass(frozen=True)
class RawConfig:
    """A configuration as read, before validation.

    Attributes
    ----------
    data : dict
        The mapping.
    base_dir : Path or None
        Directory that relative paths in it are relative to.
    origin : str
        Where it came from, for messages.
    path : Path or None
        The file it was read from (None for a mapping given in code).
    """

    data: dict
    base_dir: Path | None
    origin: str
    path: Path | None = None


def packaged_configs() -> dict[str, Path]:
    """The configurations shipped with radarmap, by name (``default``, ``oxford``, ...)."""
    found = {}
    folder = importlib.resources.files("radarmap.configs")
    for entry in folder.iterdir():
        if entry.name.endswith(".yaml"):
            found[entry.name[: -len(".yaml")]] = Path(str(entry))
    return dict(sorted(found.items()))


def locate_config(argument: str | Path | None) -> Path:
    """Return the config file named on the command line: a path, or a packaged config's name.

    ``None`` is the packaged ``default`` config.
    """
    if argument is None:
        argument = "default"
    path = Path(argument)
    if path.is_file():
        return path
    packaged = packaged_configs()
    if str(argument) in packaged:
        return packaged[str(argument)]
    if path.exists():
        raise ConfigError(f"{path}: is a directory, expected a YAML config file")
    raise ConfigError(f"{argument}: no such config file, and no packaged config of that name"
                      f"{suggest(str(argument), list(packaged))}; packaged: {', '.join(packaged)}")


def load_config(path: str | Path) -> RawConfig:
    """Read a YAML config file. Relative paths inside it are relative to its folder (for a
    packaged config of an installed copy, see :func:`base_for`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read config: {exc}") from exc
    data = parse_yaml(text, str(path))
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of {', '.join(TOP_LEVEL_KEYS)} at the top level, "
                          f"got {type(data).__name__}")
    return RawConfig(data, config_base_dir(path), str(path), path)


def config_base_dir(path: Path) -> Path:
    """The folder a config file's relative paths are taken from (:func:`base_for`)."""
    return base_for(path.resolve().parent, Path(str(importlib.resources.files("radarmap.configs"))).resolve(),
                    Path.cwd())


def base_for(folder: Path, packaged: Path, working: Path) -> Path:
    """A config file's own ``folder``; for a packaged config of an installed copy (``packaged``
    not a source checkout's ``configs/``, beside its ``pyproject.toml``), ``configs/`` in the
    ``working`` folder where there is one. The packaged configs point at data beside the
    repository (``../../shared/data/real`` from ``configs/``): an installed copy, in
    site-packages, finds it when run from the repository's root, as the README's commands run."""
    if folder != packaged or (packaged.parent / "pyproject.toml").is_file():
        return folder
    return working / "configs" if (working / "configs").is_dir() else folder


def split_override(item: str, example: str = "detector.pfa=1e-4") -> tuple[str, Any]:
    """Split ``KEY=VALUE`` into the key and the value read as YAML."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. {example}")
    return key, override_value(text, key)


def override_value(text: str, key: str) -> Any:
    """Read the VALUE of ``--set KEY=VALUE`` as YAML; strings are marked as given on the command line."""
    value = parse_yaml(text, f"--set {key}")
    return CommandLineValue(value) if isinstance(value, str) else value


def apply_overrides(config: RawConfig, overrides: Iterable[str]) -> RawConfig:
    """Apply ``KEY=VALUE`` overrides in their order; VALUE is read as YAML (``1e-4`` is a float,
    ``[1, 2]`` a list).

    Keys are dotted paths (``detector.pfa``); intermediate mappings are created as needed.
    Switching a component, by its ``type`` or by a whole slot (``detector=os``,
    ``detector={type: os, n_train: 10}``), starts that slot from the new component's defaults
    and applies again the parameters given for the slot before it (those the new mapping does
    not name itself): ``--set detector.pfa=1e-3 --set detector=os`` is OS at 1e-3, and of two
    switches of one slot the later wins.
    """
    data = copy.deepcopy(config.data)
    given: dict[str, list[tuple[str, Any]]] = {}        # per slot, the parameters set so far
    for key, value in (split_override(item) for item in overrides):
        parts = key.split(".")
        slot = parts[0]
        if slot in COMPONENT_SLOTS and (len(parts) == 1 or (len(parts) == 2 and parts[1] == "type")):
            if len(parts) == 2:
                current = data.get(slot)
                if (current.get("type") if isinstance(current, dict) else current) == value:
                    continue                             # the same component: its parameters stay
                data[slot], named = {"type": value}, {"type"}
            else:
                data[slot] = value
                named = set(value) if isinstance(value, dict) else {"type"}
            for earlier, earlier_value in given.get(slot, []):
                if earlier.split(".")[1] not in named:
                    _set_key(data, earlier, earlier_value)
            continue
        _set_key(data, key, value)
        if slot in COMPONENT_SLOTS:
            given.setdefault(slot, []).append((key, value))
    return RawConfig(data, config.base_dir, config.origin, config.path)


def _set_key(data: dict[str, Any], key: str, value: Any) -> None:
    """Set the dotted ``key`` of ``data`` to ``value``, creating mappings on the way."""
    parts = key.split(".")
    if any(not p for p in parts):
        raise ConfigError(f"--set {key}: empty component in the key")
    if parts[0] not in TOP_LEVEL_KEYS:
        raise ConfigError(f"{key}: unknown top-level key {parts[0]!r}{suggest(parts[0], list(TOP_LEVEL_KEYS))}; "
                          f"accepted: {', '.join(TOP_LEVEL_KEYS)}")
    node = data
    for depth, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif isinstance(child, str) and parts[0] in COMPONENT_SLOTS and depth == 0:
            child = node[part] = {"type": child}
        elif not isinstance(child, dict):
            raise ConfigError(f"{'.'.join(parts[: depth + 1])}: is {child!r}, not a mapping; "
                              f"cannot set {key}")
        node = child
    node[parts[-1]] = value


@dataclass(frozen=True)
class OutputParams:
    """The ``output`` section.

    Attributes
    ----------
    dir : str
        Output folder, relative to the working directory (``--out`` overrides it).
    exporters : tuple
        Exporter names, or mappings ``{type: name, ...parameters}``.
    predictive_warm_up_scans : int
        Scans that update the map before the next-scan predictive score counts
        (:mod:`radarmap.predictive`), >= 0.
    """

    dir: str = "out"
    exporters: tuple[Any, ...] = ("npz", "png", "nav2")
    predictive_warm_up_scans: int = 5

    def __post_init__(self) -> None:
        check_range("predictive_warm_up_scans", self.predictive_warm_up_scans, low=0)


def check_top_level(data: Mapping[str, Any], origin: str) -> None:
    """Reject unknown top-level keys and missing component slots."""
    for key in data:
        if key not in TOP_LEVEL_KEYS:
            raise ConfigError(f"{key}: unknown top-level key{suggest(str(key), list(TOP_LEVEL_KEYS))} "
                              f"in {origin}; accepted: {', '.join(TOP_LEVEL_KEYS)}")
    for slot in REQUIRED_SLOTS:
        if slot not in data:
            raise ConfigError(f"{slot}: missing in {origin}; every config names its {', '.join(REQUIRED_SLOTS)}")
