"""The base class for scan sources: the ``max_scans`` limit and the count of scans yielded."""

from __future__ import annotations

from collections.abc import Iterator
from typing import ClassVar

from .params import SourceParams
from .types import BuildContext, GridSpec, GroundTruth, Scan


class ScanSource:
    """Base class for sources. Subclasses implement :meth:`_scans`.

    Iterating the source yields at most ``params.max_scans`` complete scans and counts them in
    ``n_scans_yielded``. Subclasses' ``Params`` inherit from :class:`radarmap.SourceParams`.
    """

    name: ClassVar[str] = ""
    Params: ClassVar[type] = SourceParams

    def __init__(self, params: SourceParams, *, context: BuildContext) -> None:
        self.params = params
        self.context = context
        self.n_scans_yielded = 0

    def _scans(self) -> Iterator[Scan]:
        """Yield every scan the source has, in time order."""
        raise NotImplementedError

    def _available_scans(self) -> int | None:
        """Number of scans :meth:`_scans` would yield, if known without reading data."""
        return None

    def __iter__(self) -> Iterator[Scan]:
        self.n_scans_yielded = 0
        limit = self.params.max_scans
        scans = self._scans()
        try:
            for scan in scans:
                self.n_scans_yielded += 1
                yield scan
                if limit is not None and self.n_scans_yielded >= limit:
                    return
        finally:
            close = getattr(scans, "close", None)
            if close is not None:
                close()

    @property
    def expected_scans(self) -> int | None:
        """Scans this source will yield, ``max_scans`` applied; None if unknown."""
        available = self._available_scans()
        limit = self.params.max_scans
        if available is None:
            return limit
        return available if limit is None else min(available, limit)

    def ground_truth(self, grid: GridSpec) -> GroundTruth | None:
        """Ground-truth occupancy on ``grid`` in the map frame, where the source knows it."""
        return None

    def describe(self) -> str:
        """One line saying what the source reads."""
        return self.name

    def close(self) -> None:
        """Release files or connections. Called at the end of every run."""
