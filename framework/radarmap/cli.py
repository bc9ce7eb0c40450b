"""The ``radarmap`` command line: run, check, plugins, evaluate, simulate, sweep, plot, emulate.

Errors meant for the user are printed as one line and exit with status 1 (2 for usage
errors); ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

from .checkpoint import CHECKPOINT_FILE, read_checkpoint
from .config import COMPONENT_SLOTS, apply_overrides, load_config, locate_config, packaged_configs, split_override
from .errors import ConfigError, DataError, PluginError, RadarmapError
from .files import check_writable_folder, staging_directory
from .formats.oxford import write_log
from .mapio import read_map_npz, read_truth_npz, write_truth_npz
from .metrics import evaluate
from .pipeline import build_pipeline
from .plugin_manager import PluginHost, own_distribution
from .registry import KINDS, Registry
from .runner import execute
from .types import BuildContext, GridSpec

PROG = "radarmap"


def _parser() -> argparse.ArgumentParser:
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

    check = commands.add_parser("check", help="validate a config and build its components, reading no data")
    check.add_argument("config", help="a YAML config file or a packaged config's name")
    overrides(check)

    commands.add_parser("plugins", help="list every component: kind, name, plugin, version")

    evaluate = commands.add_parser("evaluate", help="score a map against ground truth (method.md section 7)")
    evaluate.add_argument("map", help="a map.npz written by radarmap run")
    evaluate.add_argument("truth", help="a truth.npz (occupied, resolution_m, origin_m), e.g. from radarmap simulate")
    evaluate.add_argument("--json", action="store_true", help="print JSON instead of a table")

    simulate = commands.add_parser("simulate", help="write a simulated log in the Oxford format, with truth.npz")
    simulate.add_argument("--scene", default="carpark", help="simulator scene (default: carpark)")
    simulate.add_argument("--out", required=True, help="an empty or new folder for the log")
    simulate.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    simulate.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                          help="a simulator parameter, e.g. --set n_scans=20 (repeatable)")
    simulate.add_argument("--db-per-count", type=float, default=0.5, help="8-bit power scale (default: 0.5)")
    simulate.add_argument("--truth-resolution", type=float, default=0.1,
                          help="cell size of truth.npz in metres (default: 0.1)")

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

    emulate = commands.add_parser("emulate", help="serve an Oxford-format log as a Navtech radar on loopback "
                                  "(Colossus over TCP)")
    emulate.add_argument("log", help="an Oxford-format log folder (radar/*.png), e.g. from radarmap simulate")
    emulate.add_argument("--port", type=int, default=6317, help="TCP port on 127.0.0.1 (default: 6317; 0: any)")
    emulate.add_argument("--rate", type=float, default=1.0,
                         help="speed relative to the log's timing (default: 1, real time; 0: as fast as read)")
    emulate.add_argument("--repeat", type=int, default=0, help="replay the log this many times (default: 0, forever)")
    emulate.add_argument("--resolution-m", type=float, default=None,
                         help="range bin size to announce (default: the log.yaml's, else Oxford's 0.0432)")
    emulate.add_argument("--keepalive-s", type=float, default=1.0, help="keep-alive period (default: 1; 0: none)")
    emulate.add_argument("--high-precision", action="store_true", help="send 16-bit bins (message type 31)")
    emulate.add_argument("--no-non-contour", action="store_true",
                         help="ignore start message 140, as an older radar would")
    emulate.add_argument("--fault", action="append", default=[], metavar="KIND@N",
                         help="inject a fault at FFT message N: drop, garbage, stall, truncate, oversize (repeatable)")
    return parser


def _say(args: argparse.Namespace, text: str) -> None:
    if not getattr(args, "quiet", False):
        print(text, flush=True)


def cmd_run(args: argparse.Namespace) -> int:
    if args.checkpoint_every is not None and args.checkpoint_every < 1:
        raise ConfigError(f"--checkpoint-every: must be a positive number of scans, got {args.checkpoint_every}")
    resume = None
    if args.resume is not None:
        if args.config is not None or args.overrides:
            raise ConfigError("--resume: continues a run with the configuration saved in its checkpoint; "
                              "give no CONFIG and no --set")
        resume = read_checkpoint(Path(args.resume) / CHECKPOINT_FILE)
        config, path = resume.config, resume.config_file
        out = args.out if args.out is not None else args.resume
    else:
        path = locate_config(args.config)
        config = apply_overrides(load_config(path), args.overrides)
        out = args.out
    assembly = build_pipeline(config, output_dir=out)
    check_writable_folder(assembly.output_dir, "output.dir")
    pipeline = assembly.pipeline
    grid = pipeline.grid
    names = " -> ".join(f"{assembly.effective_config[slot]['type']}"
                        for slot in ("noise_model", "detector", "likelihood", "filter"))
    _say(args, f"radarmap {own_distribution()[1]}: {path}")
    _say(args, f"source    {pipeline.source.describe()}")
    _say(args, f"pipeline  {names}; grid {grid.shape[1]} x {grid.shape[0]} cells of {grid.resolution_m} m")
    if resume is not None:
        _say(args, f"resume    after scan {resume.scans_yielded} of the checkpoint in {args.resume}")
    with _progress(not args.quiet):
        report = execute(assembly, config_file=None if path is None else str(path), config=config,
                         checkpoint_every=args.checkpoint_every, resume=resume)
    record = report.record
    times = ", ".join(f"{stage} {value:.2f} s" for stage, value in record["timings_s"].items())
    _say(args, f"processed {record['scans']['processed']} scans in {record['wall_time_s']:.1f} s "
               f"({record['scans_per_second']} scans/s): {times}")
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


@contextlib.contextmanager
def _progress(enabled: bool):
    """Switch the progress display off for one run (it reads RADARMAP_PROGRESS)."""
    before = os.environ.get("RADARMAP_PROGRESS")
    if not enabled:
        os.environ["RADARMAP_PROGRESS"] = "0"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("RADARMAP_PROGRESS", None)
        else:
            os.environ["RADARMAP_PROGRESS"] = before


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "n/a" if value is None else str(value)


def cmd_check(args: argparse.Namespace) -> int:
    path = locate_config(args.config)
    assembly = build_pipeline(apply_overrides(load_config(path), args.overrides))
    effective = assembly.effective_config
    print(f"{path}: ok")
    print(yaml.safe_dump(effective, sort_keys=False, default_flow_style=None).rstrip())
    return 0


def cmd_plugins(args: argparse.Namespace) -> int:
    host = PluginHost()
    rows = [("KIND", "NAME", "PLUGIN", "DISTRIBUTION")]
    for kind in KINDS:
        for entry in Registry(kind, host).entries.values():
            rows.append((kind, entry.name, entry.plugin.name, f"{entry.plugin.distribution} {entry.plugin.version}"))
    for name, info in host.info.items():
        for hook in ("radarmap_run_started", "radarmap_scan_done", "radarmap_run_finished"):
            if any(impl.plugin_name == name for impl in getattr(host.pm.hook, hook).get_hookimpls()):
                rows.append(("observer", name.rsplit(".", 1)[-1], name, f"{info.distribution} {info.version}"))
                break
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


def cmd_simulate(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(f"--out: {out} exists and is not an empty folder")
    check_writable_folder(out, "--out")
    if not 0.0 < args.db_per_count <= 2.0:
        raise ConfigError(f"--db-per-count: must be in (0, 2], got {args.db_per_count}")
    if args.seed < 0:
        raise ConfigError(f"--seed: must be a non-negative integer, got {args.seed}")
    section: dict[str, object] = {"type": "simulator", "scene": args.scene}
    for item in args.overrides:
        key, value = split_override(item, example="n_scans=20")
        section[key] = value
    # the same random stream as `radarmap run` gives the source of a config with this seed
    source_seed = np.random.SeedSequence(args.seed).spawn(len(COMPONENT_SLOTS) + 1)[0]
    context = BuildContext(grid=GridSpec(), rng=np.random.default_rng(source_seed))
    source = Registry("source", PluginHost()).create(section, "source", context)
    if not hasattr(source, "truth_grid"):
        raise ConfigError(f"--scene: source {source.name!r} has no scene to write ground truth from")
    try:
        truth_grid = source.truth_grid(args.truth_resolution)
    except ValueError as exc:
        raise ConfigError(f"--truth-resolution: {exc}") from exc
    print(f"simulating {source.describe()}", flush=True)
    with staging_directory(out) as stage:
        n = write_log(source, stage, db_per_count=args.db_per_count)
        write_truth_npz(stage / "truth.npz", source.ground_truth(truth_grid))
        (stage / "log.yaml").write_text(_log_config(args, source), encoding="utf-8")
    print(f"wrote {n} scans to {out}/radar, {out}/gt/radar_odometry.csv, {out}/truth.npz; "
          f"map it with: radarmap run {out / 'log.yaml'}")
    return 0


def _log_config(args: argparse.Namespace, source: object) -> str:
    """A config that maps the written log like the scene's packaged config maps the simulation."""
    packaged = packaged_configs()
    base = load_config(packaged.get(args.scene, packaged["default"])).data
    base["source"] = {"type": "oxford", "path": ".", "resolution_m": source.params.resolution_m,
                      "db_per_count": args.db_per_count, "truth": "truth.npz"}
    base["output"] = dict(base.get("output") or {}, dir="out")
    header = (f"# Maps the log written by `radarmap simulate --scene {args.scene} --seed {args.seed}`;\n"
              "# paths are relative to this file.\n")
    return header + yaml.safe_dump(base, sort_keys=False, default_flow_style=None)


def cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import parse_grid, run_sweep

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
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from .plots import plot_sweep

    written = plot_sweep(Path(args.folder))
    print("wrote     " + ", ".join(str(p) for p in written), flush=True)
    return 0


def cmd_emulate(args: argparse.Namespace) -> int:
    from .emulator import Emulator, Fault, OxfordLog

    if not 0 <= args.port <= 65535:
        raise ConfigError(f"--port: must be 0 to 65535, got {args.port}")
    if args.rate < 0:
        raise ConfigError(f"--rate: must be 0 or positive, got {args.rate}")
    if args.repeat < 0:
        raise ConfigError(f"--repeat: must be 0 (forever) or positive, got {args.repeat}")
    try:
        faults = [Fault.parse(text) for text in args.fault]
    except ValueError as exc:
        raise ConfigError(f"--fault: {exc}") from None
    path = Path(args.log)
    resolution_m = args.resolution_m
    if resolution_m is None:
        resolution_m = _log_resolution(path) or 0.0432
    if not 0.0 < resolution_m < 6.5:
        raise ConfigError(f"--resolution-m: must be in (0, 6.5), got {resolution_m}")
    log = OxfordLog(path, resolution_m)
    configuration = log.configuration(high_precision=args.high_precision)
    emulator = Emulator(log.rows(args.repeat), configuration, port=args.port, rate=args.rate,
                        keepalive_s=args.keepalive_s, faults=faults, non_contour=not args.no_non_contour)

    def ready(server: Emulator) -> None:
        print(f"emulating a Navtech radar on 127.0.0.1:{server.port}: {path}, {len(log.files)} scans of "
              f"{configuration.azimuth_samples} x {configuration.range_in_bins} bins of {resolution_m} m at "
              f"{configuration.rotation_hz:g} Hz; map from it with source: {{type: navtech, port: {server.port}}}",
              flush=True)

    try:
        emulator.serve(on_ready=ready)
    except OSError as exc:
        raise DataError(f"--port {args.port}: cannot listen ({exc.strerror or exc})") from None
    print(f"replayed {emulator.messages_sent} FFT messages to {emulator.connections} connections", flush=True)
    return 0


def _log_resolution(path: Path) -> float | None:
    """The range resolution the log's own log.yaml (from radarmap simulate) gives, if any."""
    try:
        source = yaml.safe_load((path / "log.yaml").read_text(encoding="utf-8")).get("source", {})
        return float(source["resolution_m"])
    except (OSError, AttributeError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return None


COMMANDS = {"run": cmd_run, "check": cmd_check, "plugins": cmd_plugins, "evaluate": cmd_evaluate,
            "simulate": cmd_simulate, "sweep": cmd_sweep, "plot": cmd_plot, "emulate": cmd_emulate}


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except RadarmapError as exc:
        if args.debug:
            traceback.print_exc()
        kind = ("config error" if isinstance(exc, ConfigError) else "data error" if isinstance(exc, DataError)
                else "plugin error" if isinstance(exc, PluginError) else "error")
        print(f"{PROG}: {kind}: {exc}", file=sys.stderr)
        return 1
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
