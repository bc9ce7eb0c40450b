"""Hook specifications: every way a plugin can extend radarmap.

Registration hooks, one per component kind of :mod:`radarmap.kinds`, are called once when the
component registries are built, after every plugin is loaded. They return component
**classes**, never instances (or :class:`radarmap.Unavailable` for a component whose optional
library is missing). Each class has a lowercase ``name`` (its config ``type``, unique within
its kind), a frozen dataclass ``Params`` and ``__init__(self, params, *, context)``, and
satisfies its kind's Protocol in :mod:`radarmap.components`; the registry checks that when the
class is registered and names what is missing. What a component *may* have (``validate``,
``report``, ``describe``, ``close``, ...) are the capability Protocols of the same module.

Observer hooks are called by the pipeline while it runs. They take no part in the
computation: progress displays, loggers and live viewers are observers. An exception raised by
an observer stops the run with an error naming its plugin.

The command hook lets a plugin add subcommands to the ``radarmap`` command line.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from typing import TYPE_CHECKING

from .markers import hookspec

if TYPE_CHECKING:
    from .types import RunInfo, RunSummary, StepResult


# -- registration hooks: one per component kind ----------------------------------------------


@hookspec
def radarmap_sources() -> Iterable[type]:
    """Return scan source classes (simulators, log readers, hardware clients), selectable as ``source.type``.

    A source satisfies :class:`radarmap.components.Source`: ``__iter__()`` yields complete
    :class:`radarmap.Scan` objects in time order and ``n_scans_yielded`` counts them; its
    ``Params`` inherits from :class:`radarmap.SourceParams` (``max_scans``, ``on_bad_scan``).
    Subclassing :class:`radarmap.ScanSource` gives all of that. It may be
    :class:`~radarmap.components.CountsScans`, :class:`~radarmap.components.HasGroundTruth`,
    :class:`~radarmap.components.Describes`, :class:`~radarmap.components.Closes`,
    :class:`~radarmap.components.SkipsBadScans`, :class:`~radarmap.components.LiveSource` and
    :class:`~radarmap.components.Reports`. The constructor validates its parameters and may
    check that files exist, but reads no scan data.

    :returns: the source classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_odometry() -> Iterable[type]:
    """Return odometry classes, selectable as ``odometry.type`` (default ``none``: the source's poses).

    An odometry satisfies :class:`radarmap.components.Odometry`: ``estimate(scan) -> Scan``
    gives each scan, in time order, its poses per azimuth in the map frame. One that counts
    what it could not do (degenerate scans) says so in ``report()``; one whose state is not in
    plain attributes is :class:`~radarmap.components.Checkpointable`.

    :returns: the odometry classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_noise_models() -> Iterable[type]:
    """Return noise model classes, selectable as ``noise_model.type``.

    A noise model satisfies :class:`radarmap.components.NoiseModel`: ``whiten(power,
    ranges_m)`` transforms a scan's values (power, or the envelope, as the model says) of
    shape ``(n_azimuths, n_bins)`` to the exponential power domain in which every detector's
    false-alarm formulas hold. It may be :class:`~radarmap.components.Reports` (fitted
    parameters go into ``run.json``).

    :returns: the noise model classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_detectors() -> Iterable[type]:
    """Return detector classes, selectable as ``detector.type``.

    A detector satisfies :class:`radarmap.components.Detector`: ``detect(power) ->
    Detections`` on whitened power, its design false-alarm probability ``pfa``, and
    ``pd(snr, detections=None)``, its probability of detection of a Swerling I target at
    every bin of the scan ``detections`` came from (edge bins have their own windows). One
    that estimates the noise is :class:`~radarmap.components.EstimatesNoise`; one that gives
    the slope of its curve too is :class:`~radarmap.components.KnowsPdSlope`.

    :returns: the detector classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_likelihoods() -> Iterable[type]:
    """Return measurement likelihood estimator classes, selectable as ``likelihood.type``.

    An estimator satisfies :class:`radarmap.components.Likelihood`: ``estimate(power,
    detections, detector) -> Likelihoods``, per bin the probability of detection given an
    occupied cell and of false alarm given an empty one, with their uncertainty. One that
    learns from the map is :class:`~radarmap.components.LearnsFromMap`; one that checks its
    detector is :class:`~radarmap.components.Validates`.

    :returns: the likelihood estimator classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_filters() -> Iterable[type]:
    """Return occupancy filter classes, selectable as ``filter.type``.

    A filter keeps its state over the map's cells (``context.store``) and satisfies
    :class:`radarmap.components.Filter`: ``update(measurements)``, ``mean_at(cells)`` and
    ``map() -> OccupancyMap`` (a mean occupancy and a variance whose meaning it states). One
    whose state is not in plain attributes is :class:`~radarmap.components.Checkpointable`.

    :returns: the filter classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_exporters() -> Iterable[type]:
    """Return map exporter classes, selectable by name in ``output.exporters``.

    An exporter satisfies :class:`radarmap.components.Exporter`: ``export(occupancy_map,
    directory) -> list[Path]`` writes its files into ``directory`` (a staging folder the run
    moves into place when every exporter has succeeded) and returns their paths.

    :returns: the exporter classes this plugin provides; ``[]`` for none.
    """


@hookspec
def radarmap_observers() -> Iterable[type]:
    """Return observer classes, selectable by name in the top-level ``observers`` list.

    An observer follows a run without taking part in it (a live view, a logger): it
    implements :class:`radarmap.components.Observer` (``run_started(info)``,
    ``scan_done(step)``, ``run_finished(summary)``). Unlike the observer hooks below, it is
    chosen and parameterised in the config (``observers: [{type: NAME, ...}]``).

    :returns: the observer classes this plugin provides; ``[]`` for none.
    """


# -- command hook: subcommands of the ``radarmap`` command line -----------------------------------


@hookspec
def radarmap_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add subcommands to the ``radarmap`` command line (as pytest's ``pytest_addoption``).

    Call ``subparsers.add_parser(NAME, help=...)``, add its arguments, and set the function
    that runs it with ``parser.set_defaults(handler=function)``; ``function(args)`` receives
    the parsed ``argparse.Namespace`` and returns the exit status. It raises
    :class:`radarmap.ConfigError` or :class:`radarmap.DataError` for the user's mistakes,
    which the command line prints as one line. A name already taken is a plugin error.

    :param subparsers: the command line's subparsers (``argparse``'s ``add_subparsers()``).
    """


# -- observer hooks: progress, logging, live viewers -------------------------------------------


@hookspec
def radarmap_run_started(info: RunInfo) -> None:
    """Called once before the first scan is read.

    :param info: the run: its effective configuration (every default filled in; empty for a
        pipeline built from objects), grid, components, the source's description and the
        number of scans to come (``info.expected_scans``, or None). The same object is passed
        to the other two observer hooks of this run.
    """


@hookspec
def radarmap_scan_done(info: RunInfo, step: StepResult) -> None:
    """Called after each scan has updated the map.

    :param info: the run, as given to ``radarmap_run_started``.
    :param step: the scan and every stage's output for it; treat it as read-only.
    """


@hookspec
def radarmap_run_finished(info: RunInfo, summary: RunSummary) -> None:
    """Called once after the last scan, before the outputs are written (also after an error).

    :param info: the run, as given to ``radarmap_run_started``.
    :param summary: scan counts and per-stage timings; ``summary.error`` is the message of the
        error that stopped the run, or None.
    """
