"""``odometry: none``: every scan keeps the poses its source gave it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from radarmap import BuildContext, Scan


class SourcePoses:
    """The source's poses, passed through unchanged (a log's odometry, a simulator's truth, or
    the identity where the source has none): the default, which changes no map."""

    name: ClassVar[str] = "none"

    @dataclass(frozen=True)
    class Params:
        """No parameters."""

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params

    def estimate(self, scan: Scan) -> Scan:
        """Return ``scan`` itself.

        Parameters
        ----------
        scan : Scan

        Returns
        -------
        Scan
        """
        return scan
