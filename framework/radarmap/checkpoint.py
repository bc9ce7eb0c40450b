"""Checkpoints of a run: the complete map state, saved atomically, from which a run resumes.

A checkpoint (``checkpoint.npz`` in the output folder) holds the configuration as the run read
it, how many scans the source had yielded, the run's counters and trajectory, the map's blocks
and the state arrays over them (:meth:`radarmap.grid.BlockStore.checkpoint_state`), and the
state of the odometry, noise model, detector, likelihood estimator and filter: every attribute that is an array, a number,
a string, a list of those, or a ``numpy.random.Generator`` (its bit generator's state). Other
attributes are caches a component rebuilds, or its parameters. A component whose state lives
elsewhere is :class:`radarmap.Checkpointable`: ``checkpoint_state() -> dict`` and
``restore_state(state)`` over such values.

Resuming rebuilds the pipeline from the saved configuration, reads the source again up to
where the checkpoint was taken (a file or simulated source gives the same scans again; a live
source, :class:`radarmap.LiveSource`, is not fast-forwarded), restores every state and goes on, so that the
map is the one an uninterrupted run with the same seed makes.
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .components import Checkpointable
from .config import RawConfig
from .errors import ConfigError, DataError, PluginError
from .files import atomic_write
from .kinds import SINGLE
from .pipeline import Pipeline
from .typecheck import CommandLineValue
from .types import RunSummary

CHECKPOINT_FILE = "checkpoint.npz"
FORMAT = 2
#: The config keys of the components whose state a checkpoint holds.
SLOTS = tuple(kind.key for kind in SINGLE if kind.checkpointed)
#: Where the map's storage goes in the checkpoint, beside the components.
STORE = "grid"
#: Where the run's trajectory so far goes.
TRAJECTORY = "trajectory"
#: Where the next-scan predictive score so far goes.
SCORE = "predictive_score"
#: Where a live run's latencies so far go.
LATENCIES = "latencies"
_SKIPPED = frozenset({"params", "spec", "context"})
_META = "__meta__"


@dataclass(frozen=True)
class Checkpoint:
    """What :func:`read_checkpoint` returns.

    Attributes
    ----------
    config : RawConfig
        The configuration the run read, overrides applied.
    config_file : str or None
    effective_config : dict
        The run's effective configuration, as JSON gives it back.
    scans_yielded : int
        Scans the source had yielded when the checkpoint was taken.
    summary : RunSummary
        The run's counters at that point.
    states : dict
        Per slot, the component state.
    path : Path or None
        The file it was read from.
    last_scan : dict or None
        The identity of the ``scans_yielded``-th scan (``radarmap.pipeline.scan_identity``;
        None in a checkpoint from before it was kept).
    """

    config: RawConfig
    config_file: str | None
    effective_config: dict[str, Any]
    scans_yielded: int
    summary: RunSummary
    states: dict[str, dict[str, Any]]
    path: Path | None = None
    last_scan: dict[str, Any] | None = None


def component_state(component: Any) -> dict[str, Any]:
    """The saved state of one component: its plain attributes, or its own ``checkpoint_state()``."""
    if isinstance(component, Checkpointable):
        return dict(component.checkpoint_state())
    state = {}
    for name, value in vars(component).items():
        if name in _SKIPPED or callable(value):
            continue
        if isinstance(value, np.random.Generator):
            state[name] = {"__generator__": value.bit_generator.state}
        elif isinstance(value, np.ndarray) or _is_plain(value):
            state[name] = value
    return state


def restore_component(component: Any, state: dict[str, Any]) -> None:
    """Put a state from :func:`component_state` back into a freshly built component."""
    if isinstance(component, Checkpointable):
        component.restore_state(state)
        return
    for name, value in state.items():
        if isinstance(value, dict) and "__generator__" in value:
            getattr(component, name).bit_generator.state = value["__generator__"]
        elif isinstance(value, list) and isinstance(getattr(component, name, None), tuple):
            setattr(component, name, tuple(value))            # JSON kept it as a list
        else:
            setattr(component, name, value)


def write_checkpoint(path: Path, pipeline: Pipeline, config: RawConfig, config_file: str | None, *,
                     scans_yielded: int | None = None, states: dict[str, dict[str, Any]] | None = None) -> Path:
    """Save the pipeline's state to ``path`` atomically (a file beside it, synced, then renamed).

    ``scans_yielded`` (default: the source's count) is where a resumed run picks up, and
    ``states`` (by slot) replace the components' current states, for a checkpoint taken as of
    the start of a scan. An interrupted write leaves the previous checkpoint as it was.
    """
    arrays: dict[str, np.ndarray] = {}
    yielded = pipeline.source.n_scans_yielded if scans_yielded is None else scans_yielded
    meta: dict[str, Any] = {
        "format": FORMAT,
        "config": config.data,
        # --set strings are relative to the folder the command ran in: kept with their places
        "command_line_values": _command_line_values(config.data),
        "working_dir": os.getcwd(),
        # each value's own folder: one read back from a checkpoint keeps the first run's
        "command_line_bases": _command_line_bases(config.data),
        "base_dir": None if config.base_dir is None else str(config.base_dir),
        "origin": config.origin,
        "config_file": config_file,
        "effective_config": json.loads(json.dumps(pipeline.config, default=str)),
        "scans_yielded": int(yielded),
        # the scan read last before it, checked when a resumed run has read as many again
        "last_scan": pipeline.identity_after(yielded),
        "summary": {k: v for k, v in asdict(pipeline.summary).items() if k != "error"},
        "states": {},
    }
    for slot in SLOTS:
        plain = {}
        if getattr(pipeline, slot) is None:
            continue
        state = states[slot] if states is not None and slot in states else component_state(getattr(pipeline, slot))
        for name, value in state.items():
            if isinstance(value, np.ndarray):
                if value.dtype.hasobject:
                    raise PluginError(f"{slot}: state {name!r} is an array of Python objects, which a checkpoint "
                                      "cannot hold (it would need pickle); keep numbers, or implement "
                                      "Checkpointable")
                arrays[f"{slot}/{name}"] = value
            else:
                plain[name] = _json_value(value, f"{slot}: state {name!r}")
        meta["states"][slot] = plain
    for name, value in pipeline.store.checkpoint_state().items():
        arrays[f"{STORE}/{name}"] = value
    for name, value in pipeline.trajectory.state().items():
        arrays[f"{TRAJECTORY}/{name}"] = value
    if pipeline.frame_in_source is not None:
        arrays[f"{TRAJECTORY}/frame_in_source"] = np.asarray(pipeline.frame_in_source, dtype=float)
    for name, value in pipeline.score.state().items():
        arrays[f"{SCORE}/{name}"] = value
    for name, value in pipeline.latencies.state().items():
        arrays[f"{LATENCIES}/{name}"] = value
    arrays[_META] = np.array(json.dumps(meta, default=str))

    def write(tmp: str) -> None:
        with open(tmp, "wb") as handle:
            np.savez(handle, **arrays)

    return atomic_write(path, write)


def read_checkpoint(path: Path) -> Checkpoint:
    """Read a checkpoint written by :func:`write_checkpoint`.

    Raises
    ------
    DataError
        If the file is missing, not a checkpoint, or of another format.
    """
    checkpoint_path = path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such checkpoint (a run writes one with --checkpoint-every N)")
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data[_META]))
            arrays = {name: data[name] for name in data.files if name != _META}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        # a file cut short, a flipped byte (a CRC), metadata that is not JSON
        raise DataError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise DataError(f"{path}: checkpoint format {found!r}, expected {FORMAT}")
    try:
        states = {slot: dict(meta["states"].get(slot, {})) for slot in (*SLOTS, STORE, TRAJECTORY, SCORE, LATENCIES)}
        for key, value in arrays.items():
            slot, _, name = key.partition("/")
            if slot not in states:
                raise DataError(f"{path}: holds state for {slot!r}, which this version of radarmap does not know "
                                f"(expected {', '.join(states)}); written by another version?")
            states[slot][name] = value
        try:
            summary = RunSummary(**meta["summary"])
        except TypeError as exc:
            raise DataError(f"{path}: its run summary does not fit this version of radarmap ({exc})") from None
        base_dir = None if meta["base_dir"] is None else Path(meta["base_dir"])
        config_file = None if meta["config_file"] is None else Path(meta["config_file"])
        data = meta["config"]
        places = meta.get("command_line_values", [])
        bases = meta.get("command_line_bases") or [meta["working_dir"]] * len(places)   # older checkpoints
        for where, base in zip(places, bases, strict=True):
            data = _marked(data, where, base)
        return Checkpoint(config=RawConfig(data, base_dir, meta["origin"], config_file),
                          config_file=meta["config_file"], effective_config=meta["effective_config"],
                          scans_yielded=int(meta["scans_yielded"]), summary=summary, states=states,
                          path=checkpoint_path, last_scan=meta.get("last_scan"))
    except (KeyError, TypeError, AttributeError, ValueError, IndexError) as exc:
        raise DataError(f"{path}: its metadata is not a checkpoint's ({type(exc).__name__}: {exc}); written by "
                        "another version of radarmap?") from None


def restore(pipeline: Pipeline, checkpoint: Checkpoint) -> None:
    """Restore every component's state from ``checkpoint`` into a pipeline built from its config.

    Raises
    ------
    ConfigError
        If the pipeline's effective configuration is not the checkpoint's (other defaults, e.g.
        after an upgrade of a plugin).
    """
    effective = json.loads(json.dumps(pipeline.config, default=str))
    saved = json.loads(json.dumps(checkpoint.effective_config))
    # where the outputs go may change (--out), and the map's memory limit (a run stopped by it
    # goes on with a higher one); everything else that makes the map may not
    for config in (effective, saved):
        config.get("grid", {}).pop("max_memory_gb", None)
    # a checkpoint from before a kind existed used that kind's default component
    for kind in SINGLE:
        if kind.default is not None and kind.key not in saved and effective.get(kind.key) == {"type": kind.default}:
            saved[kind.key] = effective[kind.key]
    differ = sorted(k for k in set(effective) | set(saved) if k != "output" and effective.get(k) != saved.get(k))
    # of the outputs, the score's warm-up changes what the run records (older checkpoints lack it)
    warm_up = "predictive_warm_up_scans"
    if warm_up in saved.get("output", {}) and saved["output"][warm_up] != effective["output"].get(warm_up):
        differ.append(f"output.{warm_up}")
    if differ:
        raise ConfigError(f"the checkpoint's configuration differs from the one rebuilt from it in "
                          f"{', '.join(differ)} (were plugins upgraded?); cannot resume")
    for slot in SLOTS:
        if getattr(pipeline, slot) is not None:
            restore_component(getattr(pipeline, slot), checkpoint.states[slot])
    try:
        pipeline.store.restore_state(checkpoint.states[STORE])
    except ValueError as exc:
        raise DataError(f"{checkpoint.path}: {exc}") from None
    except KeyError as exc:
        raise DataError(f"{checkpoint.path}: its map state lacks {exc}; written by another version of "
                        "radarmap?") from None
    if checkpoint.states[TRAJECTORY]:
        pipeline.trajectory.restore(checkpoint.states[TRAJECTORY])
        pipeline.frame_in_source = checkpoint.states[TRAJECTORY].get("frame_in_source")
    # a checkpoint from before the predictive score: scored from the resumed scans on
    if checkpoint.states[SCORE]:
        pipeline.score.restore(checkpoint.states[SCORE])
    # a checkpoint from before the latencies were kept: counted from the resumed scans on
    if checkpoint.states[LATENCIES]:
        pipeline.latencies.restore(checkpoint.states[LATENCIES])


def _command_line_values(data: Any, where: tuple = ()) -> list[list]:
    """The places (keys and indices) of the ``--set`` strings in a raw config."""
    if isinstance(data, CommandLineValue):
        return [list(where)]
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in _command_line_values(v, (*where, k))]
    if isinstance(data, list):
        return [p for i, v in enumerate(data) for p in _command_line_values(v, (*where, i))]
    return []


def _command_line_bases(data: Any) -> list[str]:
    """The folder each ``--set`` string of a raw config is relative to, in the order of
    :func:`_command_line_values`: where it was given, or where the run it came from ran."""
    if isinstance(data, CommandLineValue):
        return [data.base or os.getcwd()]
    if isinstance(data, dict):
        return [b for v in data.values() for b in _command_line_bases(v)]
    if isinstance(data, list):
        return [b for v in data for b in _command_line_bases(v)]
    return []


def _marked(data: Any, where: list, working_dir: str) -> Any:
    """``data`` with the string at ``where`` marked as given with ``--set`` in ``working_dir``."""
    if not where:
        return CommandLineValue(data, base=working_dir) if isinstance(data, str) else data
    head, rest = where[0], where[1:]
    if isinstance(data, dict) and head in data:
        return {**data, head: _marked(data[head], rest, working_dir)}
    if isinstance(data, list) and isinstance(head, int) and 0 <= head < len(data):
        return [*data[:head], _marked(data[head], rest, working_dir), *data[head + 1:]]
    return data


def _json_value(value: Any, what: str) -> Any:
    """``value`` with numpy scalars as Python's, at any depth (tuples as lists); a value JSON
    cannot hold is a PluginError naming ``what``."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_json_value(v, what) for v in value]
    if isinstance(value, dict):
        return {k: _json_value(v, what) for k, v in value.items()}
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise PluginError(f"{what} is a {type(value).__name__}, which a checkpoint cannot hold; keep numbers, "
                      "strings, lists and arrays, or implement Checkpointable")


def _is_plain(value: Any) -> bool:
    if value is None or isinstance(value, (bool, int, float, str, np.bool_, np.integer, np.floating)):
        return True
    if isinstance(value, (list, tuple)):
        return all(_is_plain(v) for v in value)
    return False
