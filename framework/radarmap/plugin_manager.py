"""The plugin host: built-in plugin modules and entry points, registered through one path.

Built-ins are named in :data:`BUILTIN_PLUGINS` and imported by name, exactly as entry-point
plugins are, so the framework imports no built-in module directly. Entry-point loading is off
when ``RADARMAP_DISABLE_PLUGIN_AUTOLOAD`` is set (tests set it), and narrowed to the named
entry points or distributions by ``RADARMAP_LOAD_PLUGINS=name1,name2``.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
from collections.abc import Iterable
from dataclasses import dataclass

import pluggy

from . import hookspecs
from .errors import PluginError
from .markers import PROJECT_NAME

BUILTIN_PLUGINS = (
    "radarmap_plugins.sources",
    "radarmap_plugins.navtech",
    "radarmap_plugins.rosbag",
    "radarmap_plugins.odometry",
    "radarmap_plugins.noise_models",
    "radarmap_plugins.detectors",
    "radarmap_plugins.likelihoods",
    "radarmap_plugins.filters",
    "radarmap_plugins.exporters",
    "radarmap_plugins.observers.progress",
    "radarmap_plugins.observers.rerun",
)

ENV_DISABLE_AUTOLOAD = "RADARMAP_DISABLE_PLUGIN_AUTOLOAD"
ENV_LOAD_PLUGINS = "RADARMAP_LOAD_PLUGINS"


@dataclass(frozen=True)
class PluginInfo:
    """Where a registered plugin comes from.

    Attributes
    ----------
    name : str
        The plugin's name in the manager (module name or entry-point name).
    distribution : str
        The installed distribution providing it.
    version : str
        That distribution's version.
    """

    name: str
    distribution: str
    version: str

    def __str__(self) -> str:
        if not self.distribution:
            return f"plugin {self.name!r} (registered in code)"
        return f"plugin {self.name!r} ({self.distribution} {self.version})"


def own_distribution() -> tuple[str, str]:
    """Return radarmap's distribution name and version ("unknown" when run from a source tree)."""
    try:
        return PROJECT_NAME, importlib.metadata.version(PROJECT_NAME)
    except importlib.metadata.PackageNotFoundError:
        return PROJECT_NAME, "unknown"


def autoload_enabled() -> bool:
    """Whether entry-point plugins are loaded, according to the environment."""
    return os.environ.get(ENV_DISABLE_AUTOLOAD, "").strip().lower() in ("", "0", "false", "no")


class PluginHost:
    """A pluggy manager with radarmap's hookspecs and a record of each plugin's origin.

    Parameters
    ----------
    load_entrypoints : bool or None
        Load third-party plugins from the ``radarmap`` entry-point group; None follows the
        environment (see the module docstring).
    plugins : iterable of module or object
        Further plugins to register (tests use this), after the built-ins.
    """

    def __init__(self, *, load_entrypoints: bool | None = None, plugins: Iterable[object] = ()) -> None:
        self.pm = pluggy.PluginManager(PROJECT_NAME)
        self.pm.add_hookspecs(hookspecs)
        self.info: dict[str, PluginInfo] = {}
        dist, version = own_distribution()
        for modname in BUILTIN_PLUGINS:
            info = PluginInfo(modname, dist, version)
            try:
                module = importlib.import_module(modname)
            except Exception as exc:
                raise PluginError(f"{info} failed to import: {type(exc).__name__}: {exc}") from exc
            self._register(module, info)
        if load_entrypoints is None:
            load_entrypoints = autoload_enabled()
        if load_entrypoints:
            self._load_entrypoints()
        for plugin in plugins:
            name = getattr(plugin, "__name__", None) or type(plugin).__name__
            self._register(plugin, PluginInfo(name, "", ""))
        try:
            self.pm.check_pending()
        except pluggy.PluginValidationError as exc:
            info = self.info.get(self.pm.get_name(exc.plugin) or "")
            raise PluginError(f"{info or 'a plugin'} implements a hook radarmap does not define: "
                              f"{_one_line(exc)}; the hooks are: {', '.join(hook_names())}") from exc

    def _register(self, plugin: object, info: PluginInfo) -> None:
        if self.pm.has_plugin(info.name):
            raise PluginError(f"{info} is registered twice (also {self.info[info.name]})")
        try:
            self.pm.register(plugin, name=info.name)
        except pluggy.PluginValidationError as exc:
            raise PluginError(f"{info} has an invalid hook implementation: {_one_line(exc)}") from exc
        except ValueError as exc:
            raise PluginError(f"{info} cannot be registered: {exc}") from exc
        self.info[info.name] = info

    def _load_entrypoints(self) -> None:
        wanted = {n.strip() for n in os.environ.get(ENV_LOAD_PLUGINS, "").split(",") if n.strip()}
        for ep in importlib.metadata.entry_points(group=PROJECT_NAME):
            dist = ep.dist.name if ep.dist is not None else "unknown distribution"
            version = ep.dist.version if ep.dist is not None else "unknown"
            if wanted and ep.name not in wanted and dist not in wanted:
                continue
            info = PluginInfo(ep.name, dist, version)
            try:
                plugin = ep.load()
            except Exception as exc:
                raise PluginError(f"{info} failed to import ({ep.value}): {type(exc).__name__}: {exc}") from exc
            self._register(plugin, info)

    def block(self, name: str) -> None:
        """Unregister the plugin called ``name`` and refuse it from now on (pluggy's ``set_blocked``).

        ``radarmap run --quiet`` blocks the progress display this way.
        """
        self.pm.set_blocked(name)
        self.info.pop(name, None)

    def plugin_of(self, plugin_name: str) -> PluginInfo:
        """The origin of the plugin registered under ``plugin_name``."""
        return self.info.get(plugin_name, PluginInfo(plugin_name, "unknown distribution", "unknown"))

    def plugins(self) -> list[PluginInfo]:
        """Every registered plugin, in registration order."""
        return list(self.info.values())


def _one_line(exc: Exception) -> str:
    return "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())


def hook_names() -> list[str]:
    """Names of all hooks radarmap defines."""
    return sorted(n for n, v in vars(hookspecs).items() if n.startswith(PROJECT_NAME + "_") and callable(v))
