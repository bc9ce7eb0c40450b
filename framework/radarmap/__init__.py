"""radarmap: radar occupancy-grid mapping with measurement likelihood filtering.

The public API for users and plugin authors: :func:`run` (a config to a finished run folder),
:func:`check`, :func:`create` (one component), the data types, the errors, and the contracts
(:mod:`radarmap.components`: a Protocol per kind and the capability Protocols; the kinds
themselves in :mod:`radarmap.kinds`). Plugins (the built-ins included) import only what is
exported here and from the documented modules ``radarmap.se2`` and ``radarmap.geometry``
(poses, bin positions), ``radarmap.projection`` (the polar-to-grid projection),
``radarmap.metrics``, ``radarmap.mapio`` (map and truth files), ``radarmap.files`` (atomic
writes) and ``radarmap.formats`` (the Oxford log format). ``radarmap.study`` holds parameter
sweeps on Dask and their plots.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from . import components
from .components import (
    CannotResume,
    Checkpointable,
    Closes,
    Commits,
    CountsScans,
    Describes,
    EstimatesNoise,
    HasGroundTruth,
    KnowsPdSlope,
    LearnsFromMap,
    LiveSource,
    NamesOutputs,
    Reports,
    SkipsBadScans,
    TabulatesPd,
    Validates,
)
from .config import packaged_configs, split_override
from .grid import BlockStore
from .errors import (
    ConfigError,
    DataError,
    MemoryLimitError,
    MissingExtra,
    ParameterError,
    PluginError,
    RadarmapError,
)
from .kinds import component_rng
from .markers import PROJECT_NAME, hookimpl
from .params import SourceParams, check_file_name, check_range
from .plugin_manager import PluginHost
from .registry import Unavailable, importable
from .run import RunReport, check, read_config, run
from .sources import ScanSource
from .types import (
    BuildContext,
    CellMeasurements,
    Detections,
    GridSpec,
    GroundTruth,
    Likelihoods,
    OccupancyMap,
    Pose2D,
    RunInfo,
    RunSummary,
    Scan,
    StepResult,
)

__all__ = [
    "PROJECT_NAME", "hookimpl", "create", "run", "check", "read_config", "packaged_configs", "split_override", "RunReport", "component_rng",
    "RadarmapError", "ConfigError", "PluginError", "DataError", "ParameterError", "MissingExtra",
    "MemoryLimitError", "BlockStore",
    "SourceParams", "check_file_name", "check_range", "ScanSource", "PluginHost", "Unavailable", "importable",
    "BuildContext", "CellMeasurements", "Detections", "GridSpec", "GroundTruth", "Likelihoods",
    "OccupancyMap", "Pose2D", "Scan", "StepResult", "RunInfo", "RunSummary",
    "components", "Validates", "Reports", "Describes", "Closes", "CountsScans", "SkipsBadScans", "LiveSource",
    "HasGroundTruth", "LearnsFromMap", "EstimatesNoise", "KnowsPdSlope", "TabulatesPd", "Checkpointable",
    "NamesOutputs", "CannotResume", "Commits",
]


def create(kind: str, mapping: Mapping[str, Any] | str, *, context: BuildContext | None = None,
           host: PluginHost | None = None) -> Any:
    """Build one component from a mapping, the way a config section is built.

    Parameters
    ----------
    kind : str
        A kind's name in :data:`radarmap.kinds.KINDS`: ``source``, ``noise_model``,
        ``detector``, ``likelihood``, ``filter``, ``exporter`` or ``observer``.
    mapping : mapping or str
        For example ``{"type": "fixed", "pfa": 1e-6}``; a bare name uses the defaults.
    context : BuildContext or None
        Defaults to the default :class:`GridSpec` and a generator seeded with 0.
    host : PluginHost or None
        Defaults to the installed plugins.

    Returns
    -------
    object
        The component.

    Examples
    --------
    >>> detector = radarmap.create("detector", {"type": "fixed", "pfa": 1e-4})
    """
    from .kinds import BY_NAME
    from .registry import Registry

    if kind not in BY_NAME:
        raise ConfigError(f"{kind}: unknown component kind; kinds: {', '.join(BY_NAME)}")
    context = context or BuildContext(grid=GridSpec(), rng=np.random.default_rng(0))
    return Registry(kind, host or PluginHost()).create(mapping, kind, context)
