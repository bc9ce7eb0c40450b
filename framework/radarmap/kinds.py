"""The table of component kinds: the one place a kind is named.

Config validation, the pipeline, the registry, checkpoints, ``run.json`` and the command line
read :data:`KINDS`. Adding a kind costs one row here, one registration hook in
:mod:`radarmap.hookspecs` and one Protocol in :mod:`radarmap.components`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from . import components
from .params import SourceParams


@dataclass(frozen=True)
class Kind:
    """One kind of component.

    Attributes
    ----------
    name : str
        The kind's name in messages and in :func:`radarmap.create` (``"detector"``).
    key : str
        Where a config names its components: a top-level key (``detector``), or a dotted path
        to a list (``output.exporters``).
    hook : str
        The registration hook that returns the kind's classes.
    protocol : type
        The Protocol every class of the kind satisfies.
    many : bool
        A list of components (exporters, observers) rather than one.
    params_base : type or None
        A class every ``Params`` of the kind inherits (sources: :class:`radarmap.SourceParams`).
    checkpointed : bool
        Whether a checkpoint saves the component's state (a source's is rebuilt by reading it
        again up to where the checkpoint was taken).
    default : str or None
        The component a config that does not name one gets (a single kind only); None: every
        config must name it.
    """

    name: str
    key: str
    hook: str
    protocol: type
    many: bool = False
    params_base: type | None = None
    checkpointed: bool = True
    default: str | None = None


#: Every kind, in pipeline order: the single components first, then the lists.
KINDS: tuple[Kind, ...] = (
    Kind("source", "source", "radarmap_sources", components.Source, params_base=SourceParams,
         checkpointed=False),
    Kind("odometry", "odometry", "radarmap_odometry", components.Odometry, default="none"),
    Kind("noise_model", "noise_model", "radarmap_noise_models", components.NoiseModel),
    Kind("detector", "detector", "radarmap_detectors", components.Detector),
    Kind("likelihood", "likelihood", "radarmap_likelihoods", components.Likelihood),
    Kind("filter", "filter", "radarmap_filters", components.Filter),
    Kind("exporter", "output.exporters", "radarmap_exporters", components.Exporter, many=True, checkpointed=False),
    Kind("observer", "observers", "radarmap_observers", components.Observer, many=True, checkpointed=False),
)

BY_NAME: dict[str, Kind] = {kind.name: kind for kind in KINDS}

#: The kinds with one component per run, which the pipeline calls in this order.
SINGLE: tuple[Kind, ...] = tuple(kind for kind in KINDS if not kind.many)

#: The kinds configured as lists.
LISTS: tuple[Kind, ...] = tuple(kind for kind in KINDS if kind.many)

#: Every top-level config key, in the order an effective config is written.
TOP_LEVEL_KEYS: tuple[str, ...] = ("seed", *(kind.key for kind in SINGLE), "grid", "output", "threads",
                                   *(kind.key for kind in LISTS if "." not in kind.key))


def stable_id(key: str) -> int:
    """A 128-bit integer that identifies ``key`` on every machine and Python version."""
    return int.from_bytes(hashlib.sha256(key.encode("utf-8")).digest()[:16], "little")


def component_seed(seed: int, key: str) -> np.random.SeedSequence:
    """The seed sequence of the component at config key ``key`` in a run seeded with ``seed``.

    Parameters
    ----------
    seed : int
        The run's seed (non-negative).
    key : str
        The component's config key: ``detector``, or ``output.exporters.npz`` for a list's
        member (its kind's key and its name).

    Returns
    -------
    numpy.random.SeedSequence
    """
    return np.random.SeedSequence([seed, stable_id(key)])


def component_rng(seed: int, key: str) -> np.random.Generator:
    """The random generator of the component at ``key`` (see :func:`component_seed`).

    It depends on the seed and the key only, so adding a kind or a component shifts no other
    component's random numbers.
    """
    return np.random.default_rng(component_seed(seed, key))
