"""``radarmap emulate``: serve an Oxford-format log as a Navtech radar on loopback."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import yaml

from radarmap import ConfigError, DataError, ParameterError
from radarmap.formats import oxford

from .codec import DEFAULT_PORT


def add_emulate_command(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``emulate`` subcommand to the ``radarmap`` command line.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The command line's subparsers.
    """
    emulate = subparsers.add_parser("emulate", help="serve an Oxford-format log as a Navtech radar on loopback "
                                    "(Colossus over TCP)")
    emulate.add_argument("log", help="an Oxford-format log folder (radar/*.png), e.g. from radarmap simulate")
    emulate.add_argument("--port", type=int, default=DEFAULT_PORT,
                         help=f"TCP port on 127.0.0.1 (default: {DEFAULT_PORT}; 0: any)")
    emulate.add_argument("--rate", type=float, default=1.0,
                         help="speed relative to the log's timing (default: 1, real time; 0: as fast as read)")
    emulate.add_argument("--repeat", type=int, default=0, help="replay the log this many times (default: 0, forever)")
    emulate.add_argument("--resolution-m", type=float, default=None,
                         help="range bin size to announce (default: the log.yaml's, else Oxford's "
                         f"{oxford.RANGE_RESOLUTION_M:g})")
    emulate.add_argument("--keepalive-s", type=float, default=1.0, help="keep-alive period (default: 1; 0: none)")
    emulate.add_argument("--high-precision", action="store_true", help="send 16-bit bins (message type 31)")
    emulate.add_argument("--no-non-contour", action="store_true",
                         help="ignore start message 140, as an older radar would")
    emulate.add_argument("--fault", action="append", default=[], metavar="KIND@N",
                         help="inject a fault at FFT message N: drop, garbage, stall, truncate, oversize (repeatable)")
    emulate.set_defaults(handler=emulate_command)


def emulate_command(args: argparse.Namespace) -> int:
    """Run ``radarmap emulate``: serve the log until it has been replayed ``--repeat`` times.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments of the ``emulate`` subcommand.

    Returns
    -------
    int
        The exit status, 0.

    Raises
    ------
    ConfigError
        For an argument out of range.
    DataError
        If the log cannot be read or the port cannot be listened on.
    """
    from .emulator import Emulator, Fault, OxfordLog     # asyncio, for this command alone

    if not 0 <= args.port <= 65535:
        raise ConfigError(f"--port: must be 0 to 65535, got {args.port}")
    if not (math.isfinite(args.rate) and args.rate >= 0):
        raise ConfigError(f"--rate: must be 0 or positive, got {args.rate}")
    if not (math.isfinite(args.keepalive_s) and args.keepalive_s >= 0):
        raise ConfigError(f"--keepalive-s: must be 0 (none) or positive seconds, got {args.keepalive_s}")
    if args.repeat < 0:
        raise ConfigError(f"--repeat: must be 0 (forever) or positive, got {args.repeat}")
    try:
        faults = [Fault.parse(text) for text in args.fault]
    except ValueError as exc:
        raise ConfigError(f"--fault: {exc}") from None
    twice = sorted({f.at for f in faults if sum(g.at == f.at for g in faults) > 1})
    if twice:
        raise ConfigError(f"--fault: message {twice[0]} has two faults; give one fault per message")
    path = Path(args.log)
    resolution_m = args.resolution_m
    if resolution_m is None:
        resolution_m = log_resolution(path) or oxford.RANGE_RESOLUTION_M
    if not 0.0 < resolution_m < 6.5:
        raise ConfigError(f"--resolution-m: must be in (0, 6.5), got {resolution_m}")
    log = OxfordLog(path, resolution_m)
    try:
        configuration = log.configuration(high_precision=args.high_precision)
    except ParameterError as exc:
        raise DataError(f"{path}: cannot be served as a Navtech radar: its configuration message would have {exc}") \
            from None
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


def log_resolution(path: Path) -> float | None:
    """The range resolution that a log's own ``log.yaml`` (from ``radarmap simulate``) gives.

    Parameters
    ----------
    path : Path
        The log folder.

    Returns
    -------
    float or None
        ``source.resolution_m`` of ``path/log.yaml`` in metres; None if there is no such file
        or it gives none.
    """
    try:
        source = yaml.safe_load((path / "log.yaml").read_text(encoding="utf-8")).get("source", {})
        return float(source["resolution_m"])
    except (OSError, AttributeError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return None
