"""A one-line progress display on the terminal: scans done, scans per second, time left, and
for a live source the latest scan's latency (from its last azimuth's arrival to the map).

It draws only when standard error is a terminal, and not before a run has taken half a
second. ``radarmap run --quiet`` blocks this plugin (pluggy's ``set_blocked``);
``RADARMAP_PROGRESS=0`` turns it off for every run of a process.
"""

from __future__ import annotations

import os
import sys
import time
from typing import TextIO

from radarmap import hookimpl

REFRESH_S = 0.2
DELAY_S = 0.5


def format_progress(done: int, total: int | None, elapsed_s: float, latency_s: float | None = None,
                    first: int = 0) -> str:
    """The progress line, e.g. ``scan 12/198  8.3 scans/s  0:22 left``.

    Parameters
    ----------
    done : int
        Scans processed.
    total : int or None
        Scans expected, where known.
    elapsed_s : float
        Time since the run started.
    latency_s : float or None
        The latest scan's latency (a live source), shown as ``latency 0.42 s``.
    first : int
        Of ``done``, the scans a resumed run found mapped (not in the rate).
    """
    rate = (done - first) / elapsed_s if elapsed_s > 0 else 0.0
    count = f"scan {done}/{total}" if total else f"scan {done}"
    line = f"{count}  {rate:.1f} scans/s"
    if total and rate > 0 and done <= total:
        left = int(round((total - done) / rate))
        line += f"  {left // 60}:{left % 60:02d} left"
    if latency_s is not None:
        line += f"  latency {latency_s:.2f} s"
    return line


class ProgressLine:
    """Redraws one status line on a terminal stream, at most every ``REFRESH_S`` seconds."""

    def __init__(self, total: int | None, stream: TextIO, done: int = 0) -> None:
        self.total = total
        self.stream = stream
        self.start = time.monotonic()
        self.last = 0.0
        self.done = self.first = done         # a resumed run's scans mapped before it
        self.width = 0
        self.latency_s: float | None = None

    def update(self, latency_s: float | None = None) -> None:
        """One more scan done; ``latency_s`` is its latency, where the source stamps its arrival."""
        self.done += 1
        self.latency_s = latency_s
        now = time.monotonic()
        if now - self.start < DELAY_S or now - self.last < REFRESH_S:
            return
        self.last = now
        self._draw(format_progress(self.done, self.total, now - self.start, self.latency_s, self.first))

    def _draw(self, line: str) -> None:
        self.stream.write("\r" + line.ljust(self.width))
        self.stream.flush()
        self.width = len(line)

    def close(self) -> None:
        if self.width:
            self._draw(format_progress(self.done, self.total, time.monotonic() - self.start, self.latency_s,
                                       self.first))
            self.stream.write("\n")
            self.stream.flush()


def enabled(stream: TextIO) -> bool:
    return os.environ.get("RADARMAP_PROGRESS", "1") != "0" and hasattr(stream, "isatty") and stream.isatty()


_lines: dict[int, ProgressLine] = {}


@hookimpl
def radarmap_run_started(info):
    if enabled(sys.stderr):
        _lines[id(info)] = ProgressLine(info.expected_scans, sys.stderr, info.scans_before)


@hookimpl
def radarmap_scan_done(info, step):
    line = _lines.get(id(info))
    if line is not None:
        line.update(step.latency_s)


@hookimpl
def radarmap_run_finished(info):
    line = _lines.pop(id(info), None)
    if line is not None:
        line.close()
