"""Component registries: name -> class for each component kind, validated when built."""

from __future__ import annotations

import dataclasses
import difflib
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ConfigError, PluginError, RadarmapError
from .params import SourceParams
from .plugin_manager import PluginHost, PluginInfo
from .typecheck import params_from_mapping
from .types import BuildContext

#: Component kind -> (registration hook, methods every class of that kind must have).
KINDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "source": ("radarmap_sources", ("__iter__",)),
    "noise_model": ("radarmap_noise_models", ("whiten",)),
    "detector": ("radarmap_detectors", ("detect", "pd")),
    "likelihood": ("radarmap_likelihoods", ("estimate",)),
    "filter": ("radarmap_filters", ("update", "mean_at", "map")),
    "exporter": ("radarmap_exporters", ("export",)),
}

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass(frozen=True)
class ComponentEntry:
    """One registered component class and the plugin that provides it."""

    kind: str
    name: str
    cls: type
    plugin: PluginInfo


def suggest(name: object, choices: list[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the closest choice, or ``""``."""
    close = difflib.get_close_matches(str(name), choices, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_class(kind: str, cls: object, plugin: PluginInfo) -> ComponentEntry:
    hook = KINDS[kind][0]
    if not isinstance(cls, type):
        raise PluginError(f"{plugin}: hook {hook} returned {cls!r}, expected a class (not an instance)")
    where = f"{plugin}: {kind} class {cls.__module__}.{cls.__qualname__}"
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not _NAME.match(name):
        raise PluginError(f"{where} needs a class attribute `name`, a lowercase identifier such as "
                          f"'my_{kind}', got {name!r}")
    params = getattr(cls, "Params", None)
    if not (isinstance(params, type) and dataclasses.is_dataclass(params)):
        raise PluginError(f"{where} needs a nested dataclass `Params` (use @dataclass(frozen=True))")
    if not params.__dataclass_params__.frozen:
        raise PluginError(f"{where}: `Params` must be a frozen dataclass (@dataclass(frozen=True))")
    if "type" in {f.name for f in dataclasses.fields(params)}:
        raise PluginError(f"{where}: `Params` may not have a field named 'type' (it selects the component)")
    if kind == "source" and not issubclass(params, SourceParams):
        raise PluginError(f"{where}: a source's `Params` must inherit from radarmap.SourceParams "
                          "so that every source takes `max_scans`")
    missing = [m for m in KINDS[kind][1] if not callable(getattr(cls, m, None))]
    if missing:
        raise PluginError(f"{where} lacks the method(s) {', '.join(missing)} that every {kind} has")
    return ComponentEntry(kind, name, cls, plugin)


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
        self.entries: dict[str, ComponentEntry] = {}
        hook = getattr(host.pm.hook, KINDS[kind][0])
        # Calling each implementation ourselves tells which plugin returned which class.
        for impl in reversed(hook.get_hookimpls()):
            plugin = host.plugin_of(impl.plugin_name)
            try:
                classes = impl.function()
            except Exception as exc:
                raise PluginError(f"{plugin}: hook {KINDS[kind][0]} raised {type(exc).__name__}: {exc}") from exc
            if classes is None:
                continue
            try:
                classes = list(classes)
            except TypeError:
                raise PluginError(f"{plugin}: hook {KINDS[kind][0]} returned {classes!r}, "
                                  "expected a list of classes") from None
            for cls in classes:
                entry = _check_class(kind, cls, plugin)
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
        entry = self.get(raw.pop("type", None), f"{where}.type")
        return entry, params_from_mapping(entry.cls.Params, raw, where, base_dir=base_dir)


def construct(entry: ComponentEntry, params: Any, where: str, context: BuildContext) -> Any:
    """Call the component's constructor; its errors become config or plugin errors."""
    try:
        return entry.cls(params, context=context)
    except RadarmapError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    except Exception as exc:
        raise PluginError(f"{entry.plugin}: {entry.kind} {entry.name!r} failed to initialise: "
                          f"{type(exc).__name__}: {exc}") from exc
