"""The ``radarmap`` command line: run, check, plugins, evaluate, evaluate-trajectory, sweep, plot, and
the plugins' commands.

Errors meant for the user are printed as one line and exit with status 1 (2 for usage
errors, 3 for a run stopped at its memory limit, with a checkpoint); ``--debug`` shows the
traceback instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import sys
import time
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path

import yaml

from .checkpoint import CHECKPOINT_FILE, read_checkpoint
from .config import RawConfig, apply_overrides, load_config, locate_config, packaged_configs
from .errors import ConfigError, DataError, MemoryLimitError, MissingExtra, PluginError, RadarmapError
from .files import check_writable_folder
from .kinds import KINDS
from .mapio import read_map_npz, read_truth_npz
from .metrics import evaluate
from .pipeline import OBSERVER_ARGUMENTS
from .plugin_manager import PluginHost, own_distribution
from .registry import Registry
from .run import check, run
from .trajectory import read_tum
from .trajectory_metrics import DEFAULT_LENGTHS_M, evaluate_trajectory
from .types import RunInfo, StepResult

PROG = "radarmap"
#: The built-in progress display, which ``radarmap run --quiet`` blocks.
PROGRESS_PLUGIN = "radarmap_plugins.observers.progress"
#: ``radarmap run --view`` with no value: start a viewer.
VIEW_SPAWN = "<spawn a viewer>"
VIEW_HELP = ("watch the run in the Rerun viewer (needs pip install 'radarmap[view]'): --view alone starts a "
             "viewer; --view FILE.rrd saves the recording in the output folder instead (watch it with "
             "rerun OUT/FILE.rrd, also while the run goes on); --view HOST:PORT streams to a viewer already "
             "running there (start one with: rerun). Takes the place of a rerun observer in the config; "
             "give the config before --view")
#: How often a run from a live source prints its latency when standard output is no terminal.
LIVE_REPORT_EVERY_S = 10.0


def _parser(host: PluginHost | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="Radar occupancy-grid mapping with measurement "
                                     "likelihood filtering.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {own_distribution()[1]}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def overrides(sub: argparse.ArgumentParser) -> None:
        sub.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                         help="override a config key, e.g. --set detector.pfa=1e-4 (repeatable)")

    run = commands.add_parser("run", help="map a log or simulation as a config describes")
    run.add_argument("config", nargs="?", help="a YAML config file or a packaged config's name "
                     f"({', '.join(packaged_configs())}); default: default (the simulated car park)")
    overrides(run)
    run.add_argument("--out", help="output folder (default: the config's output.dir)")
    run.add_argument("--quiet", action="store_true", help="print only errors")
    run.add_argument("--checkpoint-every", type=int, metavar="N",
                     help="save the complete map state to OUT/checkpoint.npz every N scans")
    run.add_argument("--resume", metavar="DIR", help="continue the interrupted run whose output folder is DIR")
    run.add_argument("--view", nargs="?", const=VIEW_SPAWN, metavar="FILE.rrd|HOST:PORT", help=VIEW_HELP)

    check = commands.add_parser("check", help="validate a config and build its components, reading no data")
    check.add_argument("config", help="a YAML config file or a packaged config's name")
    overrides(check)

    commands.add_parser("plugins", help="list every component: kind, name, plugin, version")

    evaluate = commands.add_parser("evaluate", help="score a map against ground truth (method.md section 7)")
    evaluate.add_argument("map", help="a map.npz written by radarmap run")
    evaluate.add_argument("truth", help="a truth.npz (occupied, resolution_m, origin_m), e.g. from radarmap simulate")
    evaluate.add_argument("--json", action="store_true", help="print JSON instead of a table")

    trajectory = commands.add_parser(
        "evaluate-trajectory", help="compare an estimated trajectory with a reference: relative pose error per "
        "frame, absolute trajectory error after SE(2) alignment, KITTI-style drift (TUM files)")
    trajectory.add_argument("estimate", help="a TUM trajectory, e.g. OUT/trajectory.tum of radarmap run")
    trajectory.add_argument("reference", help="the reference TUM trajectory (ground truth)")
    trajectory.add_argument("--lengths", default=",".join(f"{v:g}" for v in DEFAULT_LENGTHS_M), metavar="L1,L2,...",
                            help="the drift's sub-sequence lengths in metres (default: %(default)s)")
    trajectory.add_argument("--max-difference", type=float, default=0.01, metavar="SECONDS",
                            help="the largest time difference of a matched pair of poses (default: %(default)s)")
    trajectory.add_argument("--json", action="store_true", help="print JSON instead of a table")

    sweep = commands.add_parser("sweep", help="run a config over a grid of parameters and seeds on Dask")
    sweep.add_argument("config", help="the base config: a YAML file or a packaged config's name")
    sweep.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                       help="a swept key and its values, e.g. --grid detector.pfa=1e-3,1e-6 (repeatable)")
    sweep.add_argument("--seeds", type=int, default=1,
                       help="runs per configuration, seeded from the config's seed on (default: 1)")
    sweep.add_argument("--scheduler", help="a Dask scheduler address (default: a local cluster)")
    sweep.add_argument("--workers", type=int, default=2, help="local cluster workers, one thread each (default: 2)")
    sweep.add_argument("--out", required=True, help="the sweep's folder: results.csv and runs/")

    plot = commands.add_parser("plot", help="draw a sweep's results: ROC and calibration curves, metrics "
                               "against each swept key")
    plot.add_argument("folder", help="a sweep's --out folder, holding results.csv")

    for name, handler in COMMANDS.items():
        commands.choices[name].set_defaults(handler=handler)
    if host is not None:
        _plugin_commands(host, commands)
    return parser


def _plugin_commands(host: PluginHost, commands: argparse._SubParsersAction) -> None:
    """Let every plugin add its subcommands; a name taken twice names both providers."""
    for impl in reversed(host.pm.hook.radarmap_commands.get_hookimpls()):
        plugin = host.plugin_of(impl.plugin_name)
        before = set(commands.choices)
        try:
            impl.function(subparsers=commands)
        except argparse.ArgumentError as exc:
            raise PluginError(f"{plugin}: radarmap_commands: {exc}") from exc
        except Exception as exc:
            raise PluginError(f"{plugin}: radarmap_commands raised {type(exc).__name__}: {exc}") from exc
        for name in set(commands.choices) - before:
            if commands.choices[name].get_default("handler") is None:
                raise PluginError(f"{plugin}: command {name!r} has no handler "
                                  "(call parser.set_defaults(handler=function))")


def _say(args: argparse.Namespace, text: str) -> None:
    if not args.quiet:
        print(text, flush=True)


def cmd_run(args: argparse.Namespace) -> int:
    if args.checkpoint_every is not None and args.checkpoint_every < 1:
        raise ConfigError(f"--checkpoint-every: must be a positive number of scans, got {args.checkpoint_every}")
    host = args.host
    if args.quiet:
        host.block(PROGRESS_PLUGIN)
    checkpoint = config = None
    if args.resume is not None:
        if args.config is not None:
            raise ConfigError("--resume: continues a run with the configuration saved in its checkpoint; "
                              "give no CONFIG (and no --set but grid.max_memory_gb)")
        checkpoint = read_checkpoint(Path(args.resume) / CHECKPOINT_FILE)
        path = checkpoint.config_file
    else:
        path = locate_config(args.config)
        config = load_config(path)
    overrides = args.overrides
    if args.view is not None:
        if checkpoint is not None:
            raise ConfigError("--view: a resumed run keeps the observers saved in its checkpoint; "
                              "give --view to a new run")
        # after the overrides: --set observers=... does not drop the view
        config, overrides = with_view(apply_overrides(config, overrides), view_observer(args.view)), []
    resumed = None if checkpoint is None else f"after scan {checkpoint.scans_yielded} of the checkpoint in {args.resume}"
    report = run(config, overrides=overrides, out=args.out if checkpoint is None else args.out or args.resume,
                 host=host, observers=[] if args.quiet else [_Console(path, resumed)],
                 checkpoint_every=args.checkpoint_every, resume=checkpoint)
    record = report.record
    times = ", ".join(f"{stage} {value:.2f} s" for stage, value in record["timings_s"].items())
    _say(args, f"processed {record['scans']['processed']} scans in {record['wall_time_s']:.1f} s "
               f"({record['scans_per_second']} scans/s): {times}")
    latency = record.get("latency_s")
    if latency:
        _say(args, f"latency   median {latency['median']:.3f} s, max {latency['max']:.3f} s over "
                   f"{latency['scans']} scans (last azimuth received to map updated)")
    if record["scans"]["skipped"]:
        _say(args, f"skipped   {record['scans']['skipped']} bad scans (on_bad_scan: skip), the first: "
                   f"{record['scans']['skipped_errors'][0]}")
    outside = record["bins_outside_grid"]
    if outside > 0.05 * (outside + record["bins_inside_grid"]):
        share = outside / (outside + record["bins_inside_grid"])
        _say(args, f"note      {share:.0%} of the informative bins fell outside the grid and were not "
                   "mapped (grid.size_m, grid.origin_m set the extent)")
    metrics = record["metrics"]
    if metrics:
        _say(args, "metrics   " + ", ".join(f"{k} {_fmt(v)}" for k, v in metrics.items()))
    _say(args, "wrote     " + ", ".join(str(p) for p in report.outputs))
    return 0


def view_observer(value: str) -> dict[str, object]:
    """The ``rerun`` observer that ``radarmap run --view [VALUE]`` asks for.

    Parameters
    ----------
    value : str
        :data:`VIEW_SPAWN` (``--view`` alone), a ``.rrd`` file or a viewer's ``HOST:PORT`` or URL.

    Returns
    -------
    dict
        The observer's config entry: ``spawn``, ``save`` or ``connect``, and nothing else.

    Raises
    ------
    ConfigError
        For a value that is none of these (a config file given after ``--view``).
    """
    if value == VIEW_SPAWN:
        return {"type": "rerun", "spawn": True, "save": None}
    if value.endswith(".rrd"):
        return {"type": "rerun", "save": value}
    if "://" in value or re.fullmatch(r"[^/\\\s]+:\d+", value):
        return {"type": "rerun", "connect": value, "save": None}
    raise ConfigError(f"--view: expected nothing (start a viewer), FILE.rrd or HOST:PORT, got {value!r} "
                      "(a config goes before --view: radarmap run CONFIG --view)")


def with_view(config: RawConfig, observer: dict[str, object]) -> RawConfig:
    """``config`` with ``observer`` in place of any ``rerun`` observer it lists."""
    listed = config.data.get("observers") or []
    if not isinstance(listed, list):
        return config                   # not a list: the run's validation says so
    kept = [o for o in listed if not (o == "rerun" or isinstance(o, dict) and o.get("type") == "rerun")]
    return dataclasses.replace(config, data={**config.data, "observers": [*kept, observer]})


class _Console:
    """Says what a run is about to read and compute, once every component is built.

    From a live source, where no progress line shows it (standard error no terminal, or
    ``RADARMAP_PROGRESS=0``), it also prints the latest latency every ``LIVE_REPORT_EVERY_S``.
    """

    name = "console"

    def __init__(self, config_file: object, resumed: str | None) -> None:
        self.config_file = config_file
        self.resumed = resumed
        self._next_report_s = 0.0

    def run_started(self, info: RunInfo) -> None:
        stages = " -> ".join(list(info.components.values())[1:])      # the first is the source
        grid = info.grid
        extent = (f"{grid.shape[1]} x {grid.shape[0]} cells" if grid.bounded
                  else f"growing in blocks of {grid.block_cells} x {grid.block_cells} cells")
        print(f"radarmap {own_distribution()[1]}: {self.config_file}", flush=True)
        print(f"source    {info.source}", flush=True)
        print(f"pipeline  {stages}; grid {extent} of {grid.resolution_m} m", flush=True)
        if self.resumed:
            print(f"resume    {self.resumed}", flush=True)

    def scan_done(self, step: StepResult) -> None:
        if step.latency_s is None or (sys.stderr.isatty() and os.environ.get("RADARMAP_PROGRESS", "1") != "0"):
            return                       # the progress line shows it (it draws on a terminal's stderr)
        now = time.monotonic()
        if now >= self._next_report_s:
            self._next_report_s = now + LIVE_REPORT_EVERY_S
            print(f"live      scan {step.scan.index}: latency {step.latency_s:.3f} s", flush=True)

    def run_finished(self, summary: object) -> None:
        pass


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "n/a" if value is None else str(value)


def cmd_check(args: argparse.Namespace) -> int:
    path = locate_config(args.config)
    effective = check(path, overrides=args.overrides, host=args.host)
    print(f"{path}: ok")
    print(yaml.safe_dump(effective, sort_keys=False, default_flow_style=None).rstrip())
    return 0


def cmd_plugins(args: argparse.Namespace) -> int:
    host = args.host
    rows = [("KIND", "NAME", "PLUGIN", "DISTRIBUTION")]
    for kind in KINDS:
        registry = Registry(kind.name, host)
        for entry in registry.entries.values():
            rows.append((kind.name, entry.name, entry.plugin.name,
                         f"{entry.plugin.distribution} {entry.plugin.version}"))
        for missing, plugin in registry.unavailable.values():
            rows.append((kind.name, missing.name, plugin.name, f"(needs {missing.package}: "
                         f"pip install 'radarmap[{missing.extra}]')"))
    for name, info in host.info.items():
        if any(impl.plugin_name == name for event in OBSERVER_ARGUMENTS
               for impl in getattr(host.pm.hook, f"radarmap_{event}").get_hookimpls()):
            # a plugin whose observer hooks follow every run: on, not chosen by name in a config
            rows.append(("observer", "(hooks)", name, f"{info.distribution} {info.version}"))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    for row in rows:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    metrics = evaluate(read_map_npz(args.map), read_truth_npz(args.truth))
    if args.json:
        print(json.dumps({k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in metrics.items()},
                         indent=2))
    else:
        width = max(len(k) for k in metrics)
        for key, value in metrics.items():
            print(f"{key.ljust(width)}  {_fmt(value)}")
    return 0


def cmd_evaluate_trajectory(args: argparse.Namespace) -> int:
    try:
        lengths = tuple(float(v) for v in args.lengths.split(",") if v.strip())
    except ValueError:
        raise ConfigError(f"--lengths: expected metres separated by commas, e.g. 10,50,100; got {args.lengths!r}") from None
    if not lengths or not all(math.isfinite(v) and v > 0 for v in lengths):
        raise ConfigError(f"--lengths: expected positive lengths in metres, got {args.lengths!r}")
    if not (math.isfinite(args.max_difference) and args.max_difference >= 0):
        raise ConfigError(f"--max-difference: expected seconds >= 0, got {args.max_difference}")
    result = evaluate_trajectory(read_tum(args.estimate), read_tum(args.reference), lengths_m=lengths,
                                 max_difference_s=args.max_difference)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    rpe, ate, drift = result["rpe_per_frame"], result["ate"]["translation_m"], result["drift"]
    print(f"matched poses        {result['matched_poses']} over {result['reference_path_m']:.1f} m of the reference")
    print(f"RPE per frame        {_fmt(rpe['translation_m']['mean'])} m mean, {_fmt(rpe['translation_m']['max'])} m max; "
          f"{_fmt(rpe['rotation_deg']['mean'])} deg mean, {_fmt(rpe['rotation_deg']['max'])} deg max")
    print(f"ATE (SE(2) aligned)  {_fmt(ate['rmse'])} m RMSE, {_fmt(ate['max'])} m max")
    print(f"drift                {_fmt(drift['translation_pct'])} %, {_fmt(drift['rotation_deg_per_100m'])} deg/100 m "
          f"over sub-sequences of {', '.join(drift['per_length'])} m")
    for length, row in drift["per_length"].items():
        print(f"  {length:>6} m           {row['pairs']} pairs: {_fmt(row['translation_pct'])} %, "
              f"{_fmt(row['rotation_deg_per_100m'])} deg/100 m")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from .study.sweep import parse_grid, run_sweep

    if not args.grid:
        raise ConfigError("--grid: give at least one swept key, e.g. --grid detector.pfa=1e-3,1e-6")
    if args.seeds < 1:
        raise ConfigError(f"--seeds: must be a positive number of runs per configuration, got {args.seeds}")
    if args.workers < 1:
        raise ConfigError(f"--workers: must be at least 1, got {args.workers}")
    grid = parse_grid(args.grid)
    path = locate_config(args.config)
    config = load_config(path)
    seed = config.data.get("seed", 0)
    if not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"seed: must be a non-negative integer, got {seed!r}")
    out = Path(args.out)
    check_writable_folder(out, "--out")
    report = run_sweep(config, grid, seeds=range(seed, seed + args.seeds), out=out, scheduler=args.scheduler,
                       workers=args.workers)
    print(f"sweep     {report.ok} runs ok, {report.failed} failed, {report.skipped} done before: {report.results}",
          flush=True)
    if report.failed:
        # a script or a cluster job that starts the sweep learns of it (the runs' errors are in the rows)
        print(f"radarmap: sweep: {report.failed} of {report.planned} runs failed; their errors are in "
              f"{report.results} (started again, the sweep runs them again)", file=sys.stderr, flush=True)
        return EXIT_RUNS_FAILED
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from .study.plots import plot_sweep

    written = plot_sweep(Path(args.folder))
    print("wrote     " + ", ".join(str(p) for p in written), flush=True)
    return 0


#: The exit status of a run stopped before the map took more than grid.max_memory_gb.
EXIT_MEMORY_LIMIT = 3
#: The exit status of a sweep of which some runs failed (the others finished and are recorded).
EXIT_RUNS_FAILED = 4

COMMANDS = {"run": cmd_run, "check": cmd_check, "plugins": cmd_plugins, "evaluate": cmd_evaluate,
            "evaluate-trajectory": cmd_evaluate_trajectory, "sweep": cmd_sweep, "plot": cmd_plot}


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as the command line shows it: one line, not the code that warned (--debug
    shows Python's own)."""
    print(f"{PROG}: warning: {message}", file=sys.stderr if file is None else file, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        host = PluginHost()         # plugins add commands, so they are loaded before parsing
        parser = _parser(host)
    except RadarmapError as exc:
        # --help and --version still answer; any command reports the broken plugin, those the
        # plugins add too, which this parser does not know
        if {"-h", "--help", "--version"} & set(argv):
            _parser(None).parse_args(argv)
        if "--debug" in argv:
            traceback.print_exc()
        print(f"{PROG}: plugin error: {exc}", file=sys.stderr)
        return 1
    args = parser.parse_args(argv)
    args.host = host
    try:
        with warnings.catch_warnings():
            if not args.debug:
                warnings.showwarning = _one_line_warning
            return args.handler(args)
    except RadarmapError as exc:
        if args.debug:
            traceback.print_exc()
        kind = ("" if isinstance(exc, MissingExtra) else "config error: " if isinstance(exc, ConfigError)
                else "data error: " if isinstance(exc, DataError) else "plugin error: " if isinstance(exc, PluginError)
                else "error: ")
        print(f"{PROG}: {kind}{exc}", file=sys.stderr)
        return EXIT_MEMORY_LIMIT if isinstance(exc, MemoryLimitError) else 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our output went away (`radarmap check ... | head`): stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except Exception as exc:  # a bug: say so in one line unless asked for the traceback
        if args.debug:
            traceback.print_exc()
        print(f"{PROG}: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
