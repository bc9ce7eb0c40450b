"""Helpers for components' ``Params`` dataclasses: range checks that name their field."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from .errors import ParameterError


def check_file_name(field: str, value: str) -> None:
    """Raise :class:`ParameterError` unless ``value`` is a plain file or folder name: not empty,
    not ``.`` or ``..``, without a path separator (an output of an exporter stays in the
    output folder).

    Parameters
    ----------
    field : str
        Name of the ``Params`` field, used in the message.
    value : str
    """
    if (not isinstance(value, str) or value in ("", ".", "..") or "/" in value or "\\" in value
            or "\0" in value):
        raise ParameterError(field, f"must be a plain file name (no folder, not empty), got {value!r}")


def check_range(
    field: str,
    value: float,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """Raise :class:`ParameterError` unless ``value`` lies in the stated interval.

    Parameters
    ----------
    field : str
        Name of the ``Params`` field, used in the message.
    value : float
        The value to check.
    low, high : float or None
        Bounds; ``None`` means unbounded on that side.
    low_open, high_open : bool
        Whether the bound itself is excluded.
    """
    too_low = low is not None and (value <= low if low_open else value < low)
    too_high = high is not None and (value >= high if high_open else value > high)
    if too_low or too_high:
        left = "(" if low_open else "["
        right = ")" if high_open else "]"
        lo = "-inf" if low is None else f"{low:g}"
        hi = "inf" if high is None else f"{high:g}"
        raise ParameterError(field, f"must be in {left}{lo}, {hi}{right}, got {value!r}")


@dataclass(frozen=True)
class SourceParams:
    """Fields every source accepts. A source's ``Params`` inherits from this class.

    Attributes
    ----------
    max_scans : int or None
        Stop after this many complete scans; ``None`` reads everything.
    on_bad_scan : "fail" or "skip"
        A scan that cannot be read (a corrupt file, bad values, no pose for it) stops the run
        with its error, or is skipped and counted in ``run.json``.
    """

    max_scans: int | None = None
    on_bad_scan: Literal["fail", "skip"] = "fail"

    def __post_init__(self) -> None:
        if self.max_scans is not None:
            check_range("max_scans", self.max_scans, low=1)
        if self.on_bad_scan not in ("fail", "skip"):
            raise ParameterError("on_bad_scan", f"expected 'fail' or 'skip', got {self.on_bad_scan!r}")
