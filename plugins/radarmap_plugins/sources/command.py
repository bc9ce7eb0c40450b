"""``radarmap simulate``: write a simulated log in the Oxford format, with its ground truth (the
map's, ``truth.npz``, and the trajectory's, ``trajectory.tum``: the true pose of every scan at
mid-revolution, in the frame of ``truth.npz``)."""

from __future__ import annotations

import argparse
from pathlib import Path

import radarmap
import yaml
from radarmap import ConfigError
from radarmap.files import check_writable_folder, staging_directory
from radarmap.formats.oxford import write_log
from radarmap.mapio import write_truth_npz
from radarmap.trajectory import TrajectoryRecorder, reference_pose, write_tum

from .oxford import MAX_SCAN_SPAN_US
from .scenes import SCENES
from .simulator import SimulatorSource


def add_simulate_command(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` subcommand to the ``radarmap`` command line.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The command line's subparsers.
    """
    simulate = subparsers.add_parser("simulate", help="write a simulated log in the Oxford format, with truth.npz")
    simulate.add_argument("--scene", default="carpark",
                          help=f"simulator scene: {', '.join(SCENES)} (default: carpark)")
    simulate.add_argument("--out", required=True, help="an empty or new folder for the log")
    simulate.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    simulate.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                          help="a simulator parameter, e.g. --set n_scans=20 (repeatable)")
    simulate.add_argument("--db-per-count", type=float, default=0.5, help="8-bit power scale (default: 0.5)")
    simulate.add_argument("--truth-resolution", type=float, default=0.1,
                          help="cell size of truth.npz in metres (default: 0.1)")
    simulate.set_defaults(handler=simulate_command)


def simulate_command(args: argparse.Namespace) -> int:
    """Run ``radarmap simulate``: the log, ``truth.npz``, ``trajectory.tum`` and a ``log.yaml`` that maps them.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments of the ``simulate`` subcommand.

    Returns
    -------
    int
        The exit status, 0.

    Raises
    ------
    ConfigError
        For an argument out of range or a simulator parameter that is not one.
    DataError
        If the output folder cannot be written.
    """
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
        key, value = radarmap.split_override(item, example="n_scans=20")
        section[key] = value
    context = radarmap.BuildContext(grid=radarmap.GridSpec(), rng=radarmap.component_rng(args.seed, "source"))
    source = radarmap.create("source", section, context=context)
    # what the oxford source reads back: file names of UNIX microseconds, revolutions of at most 1 s
    if source.params.start_time_us < 0:
        raise ConfigError(f"--set start_time_us: the log's files are named by UNIX time in microseconds; "
                          f"expected >= 0, got {source.params.start_time_us}")
    if 1e6 / source.params.scan_rate_hz > MAX_SCAN_SPAN_US:
        raise ConfigError(f"--set scan_rate_hz: the oxford source reads revolutions of at most "
                          f"{MAX_SCAN_SPAN_US / 1e6:g} s; expected >= {1e6 / MAX_SCAN_SPAN_US:g} Hz, got "
                          f"{source.params.scan_rate_hz:g}")
    top_db = 255 * args.db_per_count
    if not 0.0 <= source.params.noise_power_db < top_db:
        # the counts clip at 0 and 255: below, every bin reads 0; above, most read 255
        raise ConfigError(f"--set noise_power_db: the log's 8-bit counts of {args.db_per_count:g} dB hold 0 to "
                          f"{top_db:g} dB; expected a noise power in [0, {top_db:g}) dB, got "
                          f"{source.params.noise_power_db:g}")
    try:
        truth_grid = source.truth_grid(args.truth_resolution)
    except ValueError as exc:
        raise ConfigError(f"--truth-resolution: {exc}") from exc
    print(f"simulating {source.describe()}", flush=True)
    truth = TrajectoryRecorder()

    def recorded(scans):
        for scan in scans:
            truth.add(*reference_pose(scan.azimuth_timestamps_us, scan.poses_per_azimuth(), scan.timestamp_us))
            yield scan

    with staging_directory(out) as stage:
        n = write_log(recorded(source), stage, db_per_count=args.db_per_count)
        write_truth_npz(stage / "truth.npz", source.ground_truth(truth_grid))
        write_tum(stage / "trajectory.tum", truth.trajectory())
        (stage / "log.yaml").write_text(_log_config(args, source), encoding="utf-8")
    print(f"wrote {n} scans to {out}/radar, {out}/gt/radar_odometry.csv, {out}/truth.npz, "
          f"{out}/trajectory.tum (the true poses); "
          f"map it with: radarmap run {out / 'log.yaml'}")
    return 0


def _log_config(args: argparse.Namespace, source: SimulatorSource) -> str:
    """A config that maps the written log like the scene's packaged config maps the simulation."""
    packaged = radarmap.packaged_configs()
    scene = source.params.scene                # --scene, or a --set scene=... after it
    base = radarmap.read_config(packaged.get(scene, packaged["default"])).data
    base["source"] = {"type": "oxford", "path": ".", "resolution_m": source.params.resolution_m,
                      "db_per_count": args.db_per_count, "truth": "truth.npz"}
    base["output"] = dict(base.get("output") or {}, dir="out")
    if source.params.output == "envelope":
        # the log's counts are then the envelope's dB: its noise is Rayleigh, not exponential power
        base["noise_model"] = {"type": "rayleigh"}
    header = (f"# Maps the log written by `radarmap simulate --scene {scene} --seed {args.seed}`;\n"
              "# paths are relative to this file.\n")
    return header + yaml.safe_dump(base, sort_keys=False, default_flow_style=None)
