"""The three kinds of error radarmap reports to its users.

The command line prints the message of any of these as one line and exits non-zero; a
traceback is shown only with ``--debug``. Messages therefore carry everything needed to act:
the key path, the file, the scan, what was found and what was expected.
"""

from __future__ import annotations


class RadarmapError(Exception):
    """Base class of errors meant for the user, not for a traceback."""


class ConfigError(RadarmapError, ValueError):
    """The user's mistake in a configuration. The message starts with the key path."""


class PluginError(RadarmapError):
    """A plugin author's mistake. The message names the plugin and its distribution."""


class DataError(RadarmapError, ValueError):
    """Bad input data: the message names the file or scan, the field and what was expected."""


class MemoryLimitError(RadarmapError):
    """The map would take the process above ``grid.max_memory_gb``; the run stops with a checkpoint."""


class ParameterError(ValueError):
    """Raised by a component's ``Params.__post_init__`` for one bad field.

    The configuration layer turns it into a :class:`ConfigError` whose key path ends in
    ``field``, e.g. ``detector.pfa: must be in (0, 1), got 2.0``.
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class MissingExtra(RadarmapError):
    """A component or command needs an optional package that is not installed.

    The message is the one line the user needs, e.g. ``source.type: rosbag needs the optional
    package rosbags: pip install 'radarmap[ros]'``.

    Parameters
    ----------
    what : str
        What needs it: ``source.type: rosbag``, ``radarmap sweep``.
    package : str
        The missing distribution(s), as the user would install them.
    extra : str
        radarmap's extra that brings it.
    """

    def __init__(self, what: str, package: str, extra: str) -> None:
        super().__init__(f"{what} needs the optional package {package}: pip install 'radarmap[{extra}]'")
        self.what = what
        self.package = package
        self.extra = extra
