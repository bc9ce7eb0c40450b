"""Config mappings to ``Params`` dataclasses and back, with key-path error messages."""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

from .errors import ConfigError, ParameterError


class CommandLineValue(str):
    """A string given with ``--set``: a relative path in it is relative to the working directory
    (``base``, where the command ran, for a value read back from a checkpoint)."""

    base: str | None

    def __new__(cls, value: str, base: str | None = None) -> CommandLineValue:
        out = super().__new__(cls, value)
        out.base = base
        return out


def closest(name: object, choices: Collection[str]) -> str | None:
    """The choice closest to ``name`` (difflib's ratio at least 0.6), or None."""
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1, cutoff=0.6)
    return close[0] if close else None


def suggest(name: object, choices: Collection[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the choice closest to ``name``, or ``""``."""
    close = closest(name, choices)
    return f" (did you mean {close!r}?)" if close is not None else ""


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if tp is Path:
        return "a path"
    if tp is type(None):
        return "null"
    if typing.get_origin(tp) is typing.Literal:
        return " or ".join(repr(a) for a in typing.get_args(tp))
    return str(tp).replace("typing.", "")


def convert(value: Any, tp: Any, where: str, base_dir: Path | None) -> Any:
    """Check ``value`` against the type annotation ``tp`` and convert it.

    Supports bool, int, float, str, Path, Literal, X | None, tuple[X, ...], tuple[X, Y],
    list[X], Mapping and Any. Raises :class:`ConfigError` naming ``where``.
    """
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        others = [a for a in args if a is not type(None)]
        errors = []
        for option in others:
            try:
                return convert(value, option, where, base_dir)
            except ConfigError as exc:
                errors.append(exc)
        if len(others) == 1:
            raise errors[0]
        raise ConfigError(f"{where}: expected {' or '.join(_type_name(a) for a in args)}, got {value!r}")
    if origin is typing.Literal:
        if value in args:
            return value
        names = [str(a) for a in args]
        raise ConfigError(f"{where}: unknown value {value!r}{suggest(str(value), names)}; "
                          f"expected one of {', '.join(names)}")
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise ConfigError(f"{where}: expected a finite number, got {value!r}")
            return float(value)
        hint = ""
        if isinstance(value, str):
            try:
                if math.isfinite(float(value)):
                    hint = " (write numbers without quotes)"
            except ValueError:
                pass
        raise ConfigError(f"{where}: expected a number, got {value!r}{hint}")
    if tp is str:
        if isinstance(value, str):
            return str(value)
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    if tp is Path:
        if not isinstance(value, (str, Path)) or not str(value):
            raise ConfigError(f"{where}: expected a path, got {value!r}")
        path = Path(value).expanduser()
        if not path.is_absolute():
            if isinstance(value, CommandLineValue):
                path = (Path(value.base) if value.base is not None else Path.cwd()) / path
            else:
                path = (Path.cwd() if base_dir is None else base_dir) / path
        return path.resolve()
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(v, args[0], f"{where}[{i}]", base_dir) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {len(value)}: {value!r}")
        return tuple(convert(v, a, f"{where}[{i}]", base_dir) for i, (v, a) in enumerate(zip(value, args)))
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        inner = args[0] if args else Any
        return [convert(v, inner, f"{where}[{i}]", base_dir) for i, v in enumerate(value)]
    if origin in (dict, Mapping) or tp in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return dict(value)
    raise ConfigError(f"{where}: radarmap cannot read a value of type {tp!r} from a config")


def params_from_mapping(
    params_cls: type,
    mapping: Mapping[str, Any],
    where: str,
    *,
    base_dir: Path | None = None,
) -> Any:
    """Build a ``Params`` dataclass from a config mapping.

    Parameters
    ----------
    params_cls : type
        A dataclass whose fields are the accepted keys.
    mapping : mapping
        The config section, without ``type``.
    where : str
        Key path of the section, the prefix of every message.
    base_dir : Path or None
        Directory that relative paths are relative to (the config file's); values given on
        the command line are relative to the working directory.

    Raises
    ------
    ConfigError
        For an unknown key (with a suggestion), a missing required key, a value of the wrong
        type, or a value the dataclass rejects.
    """
    fields = {f.name: f for f in dataclasses.fields(params_cls) if f.init}
    hints = typing.get_type_hints(params_cls)
    kwargs = {}
    for key, value in mapping.items():
        if key not in fields:
            raise ConfigError(f"{where}.{key}: unknown parameter{suggest(str(key), list(fields))}; "
                              f"accepted: {', '.join(sorted(fields)) or '(none)'}")
        kwargs[key] = convert(value, hints[key], f"{where}.{key}", base_dir)
    missing = [n for n, f in fields.items() if n not in kwargs
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"{where}.{missing[0]}: missing required parameter")
    try:
        return params_cls(**kwargs)
    except ParameterError as exc:
        raise ConfigError(f"{where}.{exc.field}: {exc.message}") from exc
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def to_plain(value: Any) -> Any:
    """Convert a ``Params`` value to YAML/JSON-friendly types (paths to strings, tuples to lists)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value) if f.init}
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, Collection) and not isinstance(value, str):
        return [to_plain(v) for v in value]
    if isinstance(value, str):
        return str(value)
    return value
