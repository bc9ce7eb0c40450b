"""Component registries: name -> class for each kind of :mod:`radarmap.kinds`, checked when built.

Each class a registration hook returns is checked against its kind's Protocol
(:mod:`radarmap.components`) when it is registered, and each built component again once
constructed (attributes set in ``__init__``, such as a detector's ``pfa``, exist only then).
"""

from __future__ import annotations

import importlib.util

import dataclasses
import inspect
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ConfigError, MissingExtra, PluginError, RadarmapError
from .kinds import BY_NAME, Kind
from .plugin_manager import PluginHost, PluginInfo
from .typecheck import closest, params_from_mapping, suggest
from .types import BuildContext

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass(frozen=True)
class ComponentEntry:
    """One registered component class and the plugin that provides it."""

    kind: str
    name: str
    cls: type
    plugin: PluginInfo


@dataclass(frozen=True)
class Unavailable:
    """Returned by a registration hook in place of a class whose optional library is missing.

    The component is not registered; a config that asks for it gets one line saying what to
    install (``source.type: rosbag needs the optional package rosbags: pip install
    'radarmap[ros]'``), and ``radarmap plugins`` lists it as unavailable.

    Attributes
    ----------
    name : str
        The component's config ``type``.
    package : str
        The missing distribution.
    extra : str
        radarmap's extra that installs it.
    """

    name: str
    package: str
    extra: str


def importable(module: str) -> bool:
    """Whether ``module`` can be imported, found without importing it (an optional library, whose
    import may take a second): for a registration hook choosing between a class and an
    :class:`Unavailable`."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):          # ValueError: sys.modules[module] is None
        return False


def protocol_members(protocol: type) -> tuple[list[str], list[str]]:
    """The methods and the data attributes a Protocol declares (in its own class body).

    Parameters
    ----------
    protocol : type
        A :class:`typing.Protocol` of :mod:`radarmap.components`.

    Returns
    -------
    methods, attributes : list of str
    """
    methods = [name for name, value in vars(protocol).items()
               if callable(value) and (not name.startswith("_") or name == "__iter__")]
    attributes = [name for name in vars(protocol).get("__annotations__", {}) if not name.startswith("_")]
    return methods, attributes


def _check_class(kind: Kind, cls: object, plugin: PluginInfo) -> ComponentEntry:
    if not isinstance(cls, type):
        raise PluginError(f"{plugin}: hook {kind.hook} returned {cls!r}, expected a class (not an instance)")
    where = f"{plugin}: {kind.name} class {cls.__module__}.{cls.__qualname__}"
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not _NAME.match(name):
        raise PluginError(f"{where} needs a class attribute `name`, a lowercase identifier such as "
                          f"'my_{kind.name}', got {name!r}")
    params = getattr(cls, "Params", None)
    if not (isinstance(params, type) and dataclasses.is_dataclass(params)):
        raise PluginError(f"{where} needs a nested dataclass `Params` (use @dataclass(frozen=True))")
    if not params.__dataclass_params__.frozen:
        raise PluginError(f"{where}: `Params` must be a frozen dataclass (@dataclass(frozen=True))")
    if "type" in {f.name for f in dataclasses.fields(params)}:
        raise PluginError(f"{where}: `Params` may not have a field named 'type' (it selects the component)")
    if kind.params_base is not None and not issubclass(params, kind.params_base):
        shared = ", ".join(f"`{f.name}`" for f in dataclasses.fields(kind.params_base))
        raise PluginError(f"{where}: a {kind.name}'s `Params` must inherit from radarmap."
                          f"{kind.params_base.__name__} so that every {kind.name} takes {shared}")
    try:
        accepted = inspect.signature(cls).parameters.values()
    except (TypeError, ValueError):
        accepted = None
    if accepted is not None and not any(p.name == "context" or p.kind is p.VAR_KEYWORD for p in accepted):
        raise PluginError(f"{where} needs `__init__(self, params, *, context)`")
    methods, _ = protocol_members(kind.protocol)
    missing = [m for m in methods if not callable(getattr(cls, m, None))]
    if missing:
        raise PluginError(f"{where} lacks the method(s) {', '.join(missing)} that every {kind.name} has "
                          f"(radarmap.components.{kind.protocol.__name__})")
    return ComponentEntry(kind.name, name, cls, plugin)


class Registry:
    """The components of one kind, by name.

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`.
    host : PluginHost
        The loaded plugins; their registration hook for ``kind`` is called here.
    """

    def __init__(self, kind: str, host: PluginHost) -> None:
        self.kind = kind
        self.spec = BY_NAME[kind]
        self.entries: dict[str, ComponentEntry] = {}
        self.unavailable: dict[str, tuple[Unavailable, PluginInfo]] = {}
        hook = getattr(host.pm.hook, self.spec.hook)
        # Calling each implementation ourselves tells which plugin returned which class.
        for impl in reversed(hook.get_hookimpls()):
            plugin = host.plugin_of(impl.plugin_name)
            try:
                classes = impl.function()
            except Exception as exc:
                raise PluginError(f"{plugin}: hook {self.spec.hook} raised {type(exc).__name__}: {exc}") from exc
            if classes is None:
                continue
            try:
                classes = list(classes)
            except TypeError:
                raise PluginError(f"{plugin}: hook {self.spec.hook} returned {classes!r}, "
                                  "expected a list of classes") from None
            for cls in classes:
                if isinstance(cls, Unavailable):
                    self.unavailable[cls.name] = (cls, plugin)
                    continue
                entry = _check_class(self.spec, cls, plugin)
                if entry.name in self.entries:
                    other = self.entries[entry.name]
                    raise PluginError(
                        f"{kind} {entry.name!r} is provided twice: by {other.plugin} "
                        f"({other.cls.__module__}.{other.cls.__qualname__}) and by {plugin} "
                        f"({cls.__module__}.{cls.__qualname__}); uninstall one, or set "
                        "RADARMAP_LOAD_PLUGINS to choose")
                self.entries[entry.name] = entry

    def names(self) -> list[str]:
        return sorted(self.entries)

    def get(self, name: object, where: str) -> ComponentEntry:
        """Return the entry called ``name``; ``where`` is the key path for the error message."""
        if isinstance(name, str) and name not in self.entries and name in self.unavailable:
            missing = self.unavailable[name][0]
            raise MissingExtra(f"{where}: {name}", missing.package, missing.extra)
        if not isinstance(name, str) or name not in self.entries:
            shown = "(missing)" if name is None else repr(name)
            raise ConfigError(f"{where}: unknown {self.kind} {shown}{suggest(name, self.names())}; "
                              f"available: {', '.join(self.names()) or '(none)'}")
        return self.entries[name]

    def create(self, section: object, where: str, context: BuildContext, *, base_dir: Path | None = None) -> Any:
        """Build a component from a config section such as ``{"type": "fixed", "pfa": 1e-6}``.

        Parameters
        ----------
        section : mapping or str
            ``type`` names the component; the other keys are its ``Params`` fields. A bare
            string is the name alone.
        where : str
            Key path of the section, for messages.
        context : BuildContext
            Passed to the component's constructor.
        base_dir : Path or None
            Directory that relative paths are relative to.
        """
        entry, params = self.params(section, where, base_dir=base_dir)
        return construct(entry, params, where, context)

    def params(self, section: object, where: str, *, base_dir: Path | None = None) -> tuple[ComponentEntry, Any]:
        """Validate ``section`` and return the entry and its ``Params`` instance."""
        if isinstance(section, str):
            section = {"type": section}
        if not isinstance(section, Mapping):
            raise ConfigError(f"{where}: expected a mapping with a 'type' key (one of "
                              f"{', '.join(self.names())}), got {section!r}")
        raw = dict(section)
        typo = closest("type", raw) if "type" not in raw else None
        if typo is not None:
            raise ConfigError(f"{where}.type: missing; {where} has {typo!r}: a misspelt 'type'? "
                              f"(one of {', '.join(self.names())})")
        entry = self.get(raw.pop("type", None), f"{where}.type")
        return entry, params_from_mapping(entry.cls.Params, raw, where, base_dir=base_dir)


def construct(entry: ComponentEntry, params: Any, where: str, context: BuildContext) -> Any:
    """Call the component's constructor; its errors become config or plugin errors.

    The built component is checked against its kind's Protocol (attributes included).
    """
    try:
        component = entry.cls(params, context=context)
    except RadarmapError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    except Exception as exc:
        raise PluginError(f"{entry.plugin}: {entry.kind} {entry.name!r} failed to initialise: "
                          f"{type(exc).__name__}: {exc}") from exc
    protocol = BY_NAME[entry.kind].protocol
    if not isinstance(component, protocol):
        methods, attributes = protocol_members(protocol)
        missing = [m for m in methods + attributes if not hasattr(component, m)]
        raise PluginError(f"{entry.plugin}: {entry.kind} {entry.name!r} has no {', '.join(missing)} once "
                          f"built, which every {entry.kind} has (radarmap.components.{protocol.__name__})")
    return component
